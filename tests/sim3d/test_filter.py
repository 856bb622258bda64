"""The estimator's filter step in C (mamtp_mj.sim3d.filter_compiled): numpy's filter bit for
bit over fleets whose environments part schedules, a singular update refused as numpy refuses
it, a kernel one ulp off refused by the load-time check, and a batched flight unchanged."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.sim3d import estimator
from mamtp_mj.sim3d.estimator import Estimator, _kalman_update
from mamtp_mj.sim3d.filter_check import FILTER_STATE, filter_agrees_with_numpy, fly_estimator
from mamtp_mj.sim3d.sensors import SensorSuite, sensor_preset
from mamtp_mj.task import TaskConfig

TIMING = SensorSuite(sensor_preset("rtk"), 1, 0, 0.002).timing


def _kernels():
    fast = estimator._fast_filter()
    assert fast is not None  # numpy's OpenBLAS found, the kernels built and checked
    return fast


class _Counting:
    """The kernels, counting the calls of each method."""

    def __init__(self, kernels):
        self.kernels, self.calls = kernels, {}

    def __getattr__(self, name):
        method = getattr(self.kernels, name)

        def counted(*args, **kwargs):
            self.calls[name] = self.calls.get(name, 0) + 1
            return method(*args, **kwargs)

        return counted


def _maker(num_envs, per_env, fast):
    def make():
        est = Estimator(sensor_preset("rtk"), TIMING, num_envs * per_env, num_envs=num_envs,
                        compiled=False)
        est._fast = fast
        return est

    return make


@given(st.integers(1, 4), st.integers(1, 4), st.integers(0, 2**31), st.integers(1, 150))
@settings(max_examples=40, deadline=None)
def test_the_compiled_filter_is_numpys_bit_for_bit(num_envs, per_env, seed, reset_at):
    counting = _Counting(_kernels())
    ours = fly_estimator(_maker(num_envs, per_env, counting), num_envs, per_env, 160,
                         reset_at if num_envs > 1 else 10**6, seed)
    theirs = fly_estimator(_maker(num_envs, per_env, None), num_envs, per_env, 160,
                           reset_at if num_envs > 1 else 10**6, seed)
    for name in FILTER_STATE:
        a, b = getattr(ours, name), getattr(theirs, name)
        assert np.array_equal(a, b) and np.array_equal(np.signbit(a), np.signbit(b)), name
    # every part of the step ran: prediction, rotation, propagation, fusion, the tables
    assert set(counting.calls) == {"predict", "rotate", "propagate", "fuse", "outputs"}


def test_a_singular_innovation_is_refused_changing_nothing():
    fast = _kernels()
    n = 3
    cov = np.zeros((n, 15, 15))  # with a zero measurement noise: H P H^T + R = 0
    arrays = [np.arange(n * 3.0).reshape(n, 3), np.ones((n, 3)), np.zeros((4, n, 3)),
              np.ones((4, n, 3)), np.zeros((n, 6))]
    before = [a.copy() for a in [cov, *arrays]]
    with pytest.raises(np.linalg.LinAlgError):
        _kalman_update(cov, 0.1, np.zeros((3, 3)), np.ones((n, 3)))
    with pytest.raises(np.linalg.LinAlgError):
        fast.fuse(None, np.full(n, 0.1), np.zeros((3, 3)), np.ones((n, 3)), cov, *arrays)
    for a, b in zip([cov, *arrays], before, strict=True):
        assert np.array_equal(a, b)


def test_a_kernel_one_ulp_off_is_refused_by_the_check():
    fast = _kernels()
    real_predict = fast.predict

    def predict_off(*args):
        rot, rotation = real_predict(*args)
        rot[0, 0, 0] = np.nextafter(rot[0, 0, 0], np.inf)
        return rot, rotation

    assert filter_agrees_with_numpy(fast, Estimator)
    assert not filter_agrees_with_numpy(_Patched(fast, predict=predict_off), Estimator)


class _Patched:
    """The kernels with some methods replaced."""

    def __init__(self, kernels, **methods):
        self.kernels, self.methods = kernels, methods

    def __getattr__(self, name):
        return self.methods.get(name) or getattr(self.kernels, name)


@pytest.mark.slow
def test_a_batched_flight_is_the_same_with_the_numpy_filter(monkeypatch, fly_three_arenas):
    """Three 3v3 arenas, one of them reset after a few steps (the schedules part), random
    commands: the estimate and the true states after every step are those flown with numpy's
    filter."""
    acts = np.random.default_rng(5).uniform(-1, 1, (10, 3, TaskConfig().n_pursuers))

    def record(env):
        return [env.true_states(), env.navigator.state.copy(), env.navigator.estimator.cov.copy()]

    compiled = fly_three_arenas(acts, record, reset_at=4)
    monkeypatch.setattr(estimator, "_fast_filter", lambda: None)
    for a, b in zip(compiled, fly_three_arenas(acts, record, reset_at=4), strict=True):
        assert np.array_equal(a, b)
