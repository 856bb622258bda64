"""The comparison that admits the compiled filter step (:mod:`filter_compiled`): two estimators,
one filtering with numpy and one with the kernels, fed the same noisy measurements of a turning
fleet over several environments (every environment on one schedule, then on their own after a
reset), must hold the same state bit for bit."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from mamtp_mj.sim3d.filter_compiled import FilterKernels
from mamtp_mj.sim3d.sensors import SensorSuite, TrueState, quat_to_mat, sensor_preset

# what a filter step writes: the nominal state, the covariance, the history of the RTK latency
# compensation, and the output predictor's tables
FILTER_STATE = ("pos", "vel", "quat", "imu_bias", "cov", "_cov_wf", "_imu_sum", "_hist_pos",
                "_hist_vel", "_rot", "_qvec")


def _truth(rng: np.random.Generator, n: int, t: float) -> TrueState:
    """A fleet of n quads turning and tilting at time t (s), with specific forces near 1 g."""
    phase = np.arange(n) + t
    half = 0.5 * (0.3 * np.sin(phase) + 0.1 * np.arange(n))
    quat = np.stack([np.cos(half), 0.05 * np.sin(phase), 0.04 * np.cos(phase), np.sin(half)], 1)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    pos = np.stack([np.cos(phase), np.sin(phase), 1.0 + 0.1 * phase], 1)
    vel = np.stack([-np.sin(phase), np.cos(phase), np.full(n, 0.1)], 1)
    omega = rng.normal(size=(n, 3)) * 0.5
    force = np.array([0.0, 0.0, 9.81]) + rng.normal(size=(n, 3))
    return TrueState(pos, quat, vel, omega, force)


def fly_estimator(make: Callable[[], object], num_envs: int = 3, per_env: int = 2,
                  ticks: int = 160, reset_at: int = 77, seed: int = 0) -> object:
    """An estimator from ``make()`` fed ``ticks`` IMU ticks of rtk-grade measurements of
    :func:`_truth`, environment 1 restarted at tick ``reset_at`` (its schedule parts from
    the others'); returns it."""
    n = num_envs * per_env
    suite = SensorSuite(sensor_preset("rtk"), per_env, list(range(num_envs)), 0.002,
                        num_envs=num_envs)
    est = make()
    rng = np.random.default_rng(seed)
    truth = _truth(rng, n, 0.0)
    est.reset(truth.pos, truth.quat, truth.vel)
    for tick in range(ticks):
        truth = _truth(rng, n, 0.002 * tick)
        if tick == reset_at:
            rows = slice(per_env, 2 * per_env)
            suite.reset([7], np.array([1]))
            est.reset(truth.pos[rows], truth.quat[rows], truth.vel[rows], np.array([1]))
        est.update(suite.sample(truth))
    return est


def filter_agrees_with_numpy(kernels: FilterKernels, estimator: type) -> bool:
    """Whether estimators (of the class ``estimator``: the ``Estimator``, which calls this
    check) filtering with ``kernels`` and with numpy end in the same state, bit for bit, after
    :func:`fly_estimator` (one quad per environment too: the products numpy does differently
    for a single row)."""
    suite = SensorSuite(sensor_preset("rtk"), 1, 0, 0.002)

    for num_envs, per_env in ((3, 2), (2, 1)):
        def make(fast: FilterKernels | None, b: int = num_envs, k: int = per_env) -> object:
            est = estimator(sensor_preset("rtk"), suite.timing, b * k, num_envs=b, compiled=False)
            est._fast = fast
            return est

        ours = fly_estimator(lambda: make(kernels), num_envs, per_env)
        theirs = fly_estimator(lambda: make(None), num_envs, per_env)
        for name in FILTER_STATE:
            a, b = getattr(ours, name), getattr(theirs, name)
            if not (np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b))):
                return False
    return bool(np.isfinite(quat_to_mat(ours.quat)).all())
