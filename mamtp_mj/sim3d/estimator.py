"""A batched error-state EKF fusing RTK GNSS and IMU, and the :class:`Navigator` that runs
sensors and estimator beside a MuJoCo simulation (arrays [N, ...] over N quads).

The filter is the standard loosely coupled GNSS/INS error-state Kalman filter (Sola 2017,
"Quaternion kinematics for the error-state Kalman filter", section 7):

- nominal state per quad: position p, velocity v (world), attitude q (wxyz), gyro bias b_g,
  accelerometer bias b_a; strapdown integration, at the filter rate (100 Hz by default), of the
  delta angle and delta velocity summed over the IMU samples in between (as PX4 EKF2 does);
- error state (15): dp, dv, dtheta (body-frame angle), db_g, db_a; its covariance is propagated
  every ``cov_every`` filter steps with the mean rate and specific force of those steps (the
  Jacobians change little in 40 ms), and before each RTK update;
- RTK update: the delayed fix is compared with the estimate's own position at the fix's sample
  time (a ring buffer of past estimated positions and velocities, one per filter step), and
  the error-state measurement matrix is ``[I, -age I, 0, 0, 0]`` (a position error ``age`` s
  ago is the present one less ``age`` times the velocity error), so latency is compensated
  without re-running the IMU history.

Heading is observable from RTK positions whenever the quad accelerates horizontally (turns),
as in any GNSS/INS without a magnetometer; in straight unaccelerated flight it drifts with the
residual gyro-z bias. With ``ideal`` sensors the estimate is the true state (pass-through).
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from mamtp_mj.sim3d.filter_check import filter_agrees_with_numpy
from mamtp_mj.sim3d.filter_compiled import FilterKernels, compiled_filter
from mamtp_mj.sim3d.predictor_compiled import compiled_predictor, compiled_yaw
from mamtp_mj.sim3d.sensors import (
    _QMAT,
    _QMUL,
    DEG,
    MUJOCO_GRAVITY,
    ArenaViews,
    Measurements,
    SensorConfig,
    SensorSuite,
    SensorTiming,
    TrueState,
    TruthReader,
    quat_mul,
    quat_to_mat,
    quat_yaw,
    rotvec_to_quat,
    skew,
)

# Initial standard deviations of the estimate's error at reset from the known take-off state
# (assumptions, docs/sensors.md): velocity and attitude are those of a quad at rest or in steady
# flight whose state is known to this accuracy; position is one RTK fix.
INIT_VEL_STD = 0.02  # m/s
INIT_ATT_STD = 0.5 * DEG  # rad, each axis
# Process-noise floor for what the IMU model leaves out (sample-and-hold integration of a
# changing acceleration, the one-physics-step lag of MuJoCo's qacc): a white acceleration of
# this density (m/s^2/sqrt(Hz)) and a white angular rate of this density (rad/s/sqrt(Hz)).
COV_PERIOD = 0.04  # s: the Navigator propagates the covariance about this often (25 Hz)
MODEL_ACCEL_DENSITY = 0.02
MODEL_GYRO_DENSITY = 0.002


_I15 = np.arange(15)
# q @ _QVEC, reshaped [N, 4, 3], has the columns q * (0, e_k), k = x, y, z (Hamilton product)
_QVEC = np.stack([quat_mul(np.eye(4), np.tile(e, (4, 1))) for e in np.eye(4)[1:]], axis=2).reshape(
    4, 12
)


def predicted_numpy(k: Any, dt: float, rows: Any, imu_sum: np.ndarray, imu_bias: np.ndarray,
                    rot: np.ndarray, qvec: np.ndarray, g: np.ndarray, pos: np.ndarray,
                    vel: np.ndarray, quat: np.ndarray, last_gyro: np.ndarray) -> np.ndarray:
    """The output predictor of :class:`Estimator` in numpy: the filter state (``pos``, ``vel``,
    ``quat``) of the quads ``rows`` carried forward over the ``k`` IMU samples (an int, or an
    int array [N] per quad) summed in ``imu_sum`` since its last step, with the step's rotation
    ``rot`` and quaternion product ``qvec``; [rows, 13] with the rates ``last_gyro`` less bias."""
    kk = k if isinstance(k, int) else k[rows][:, None]
    tau = kk * dt
    mean = imu_sum[rows] * (1.0 / kk) - imu_bias[rows]
    acc = (rot[rows] @ mean[:, 3:6, None])[:, :, 0] + g
    vel0 = vel[rows]
    v = vel0 + acc * tau
    p = pos[rows] + (vel0 + v) * (0.5 * tau)
    # q * (1, w tau / 2): the small-angle rotation over tau (a few ms), renormalized
    q = quat[rows] + (qvec[rows] @ mean[:, 0:3, None])[:, :, 0] * (0.5 * tau)
    q /= np.sqrt(np.einsum("ni,ni->n", q, q))[:, None]
    omega = last_gyro[rows] - imu_bias[rows, 0:3]
    return np.concatenate([p, q, v, omega], axis=1)


def _agrees_with_numpy(predict: Callable[..., np.ndarray], n: int = 64) -> bool:
    """Whether ``predict`` gives :func:`predicted_numpy` bit for bit on random states (every
    form of ``k`` and ``rows``)."""
    rng = np.random.default_rng(0)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    arrays = (rng.normal(size=(n, 6)) * 3, rng.normal(size=(n, 6)) * 0.1, quat_to_mat(quat),
              (quat @ _QVEC).reshape(-1, 4, 3), np.array([0.0, 0.0, -9.81]),
              rng.normal(size=(n, 3)) * 3, rng.normal(size=(n, 3)), quat, rng.normal(size=(n, 3)))
    rows = rng.permutation(n)[: n // 2].astype(np.int64)
    raw = np.concatenate([arrays[5], arrays[7], arrays[6], arrays[8] - arrays[1][:, 0:3]], 1)
    k_env = rng.integers(0, 6, n // 2)  # per pair of quads, some without a sample (0)
    k_quad = np.repeat(k_env, 2)
    want = predicted_numpy(np.maximum(k_quad, 1), 0.002, slice(None), *arrays)
    want[k_quad == 0] = raw[k_quad == 0]
    for k in (3, rng.integers(1, 6, n)):
        for sel, idx in ((slice(None), None), (rows, rows)):
            if not np.array_equal(predict(k, 0.002, idx, arrays),
                                  predicted_numpy(k, 0.002, sel, *arrays)):
                return False
    return (np.array_equal(predict(k_env, 0.002, None, arrays, 2), want)
            and np.array_equal(predict(k_env, 0.002, rows, arrays, 2), want[rows]))


@functools.cache
def _fast_predictor() -> Callable[..., np.ndarray] | None:
    """The compiled predictor, checked once per process (None: numpy predicts)."""
    return compiled_predictor(_agrees_with_numpy)


@functools.cache
def _fast_yaw() -> Callable[[np.ndarray, np.ndarray], np.ndarray] | None:
    """The compiled headings (:func:`compiled_yaw`), built once per process (None: numpy)."""
    return compiled_yaw()


@functools.cache
def _fast_filter() -> FilterKernels | None:
    """The compiled filter step, checked once per process (None: numpy filters)."""
    return compiled_filter(_QMAT, _QMUL, _QVEC,
                           functools.partial(filter_agrees_with_numpy, estimator=Estimator))


class Estimator:
    """Error-state EKF for N quads; feed it every IMU tick's :class:`Measurements`.

    The IMU samples are summed into delta angles and delta velocities and the filter steps every
    ``update_every`` IMU ticks (PX4 EKF2 does the same: a 1 kHz IMU, a 100 Hz filter), so the
    per-tick cost is one addition; the covariance is propagated every ``cov_every`` filter
    steps and before each RTK fusion. ``state`` is [N, 13]: position (3, world m), quaternion
    (4, wxyz), velocity (3, world m/s), angular rate (3, body rad/s: the last gyro sample less
    the estimated bias); ``yaw`` [N] rad. Both are given at every IMU tick (output predictor).

    ``num_envs`` = B > 1: the N = B x n quads are B environments of n each, with their own
    tick, filter schedule and fixes (the ticks of the :class:`Measurements`, arrays [B]); every
    operation is per quad, done on the environments whose schedule asks for it, so each
    environment's estimate is exactly that of a filter of its n quads alone. While every
    environment keeps one schedule (always for B = 1; for B > 1 until one of them is reset or
    stepped alone) the per-environment counters are all equal and the filter takes a path
    with no masking: scalar schedule decisions and whole-array operations (``_sync``).
    """

    def __init__(
        self,
        config: SensorConfig,
        timing: SensorTiming,
        n_quads: int,
        update_every: int = 5,
        cov_every: int = 4,
        gravity: np.ndarray = MUJOCO_GRAVITY,
        num_envs: int = 1,
        compiled: bool = True,
    ) -> None:
        if not (isinstance(update_every, int) and update_every >= 1):
            raise ValueError(f"update_every={update_every!r}: must be an int >= 1 IMU ticks")
        if not (isinstance(cov_every, int) and cov_every >= 1):
            raise ValueError(f"cov_every={cov_every!r}: must be an int >= 1 filter steps")
        if not (isinstance(num_envs, int) and num_envs >= 1 and n_quads % num_envs == 0):
            raise ValueError(f"num_envs={num_envs!r}: must be an int >= 1 dividing n_quads={n_quads}")
        self.cov_every = cov_every
        self.config = config
        self.timing = timing
        self.n = n_quads
        self.num_envs = num_envs
        self.per_env = n_quads // num_envs
        self.update_every = update_every
        self._g = np.array(gravity, float).reshape(3)  # m/s^2, world frame
        c, dt = config, timing.imu_dt
        self._dt = dt
        self._r_meas = np.diag(np.maximum(c.rtk_std**2, 1e-12))
        q_vel = c.accel_noise_density**2 + MODEL_ACCEL_DENSITY**2
        q_att = c.gyro_noise_density**2 + MODEL_GYRO_DENSITY**2
        self._q_density = np.repeat(
            [0.0, q_vel, q_att, max(c.gyro_bias_walk**2, 1e-16), max(c.accel_bias_walk**2, 1e-14)],
            3,
        )
        hist = timing.latency_ticks // update_every + 4
        self._hist_pos = np.zeros((hist, n_quads, 3))
        self._hist_vel = np.zeros((hist, n_quads, 3))
        self._all = np.arange(num_envs)
        self._n_sum = np.zeros(num_envs, dtype=np.int64)
        self._cov_span = np.zeros(num_envs)
        self._cov_steps = np.zeros(num_envs, dtype=np.int64)
        self._fixes: list[list[tuple[np.ndarray, int]]] = [[] for _ in range(num_envs)]
        # every environment on one schedule (reset together, every tick over all of them): the
        # per-environment counters are equal, element 0 speaks for all and the sample count,
        # covariance span and steps are the scalars _k, _cspan, _csteps (written to their
        # arrays when the schedules part, _desync)
        self._sync = True
        self._k, self._cspan, self._csteps = 0, 0.0, 0
        self._fdt = np.zeros((n_quads, 15, 15))  # F dt of _propagate_cov_all
        self._fdt_span = -1.0
        z3 = np.zeros((n_quads, 3))
        self.pos, self.vel, self._last_gyro = z3.copy(), z3.copy(), z3.copy()
        self.quat = np.tile([1.0, 0.0, 0.0, 0.0], (n_quads, 1))
        self.imu_bias = np.zeros((n_quads, 6))  # estimated gyro (rad/s) then accel (m/s^2) bias
        self.cov = np.zeros((n_quads, 15, 15))
        self._imu_sum = np.zeros((n_quads, 6))
        self._cov_wf = np.zeros((n_quads, 6))  # rate and specific force times time since propagation
        self._rot = np.tile(np.eye(3), (n_quads, 1, 1))
        self._qvec = np.zeros((n_quads, 4, 3))
        self._out: np.ndarray | None = None
        self._only: np.ndarray | None = None  # rows of the output kept fresh (see only_envs)
        self._only_out = np.zeros((n_quads, 13))
        self._only_yaw = np.zeros(n_quads)
        # the filter step in C where it could be built (filter_compiled, bit for bit)
        self._fast = _fast_filter() if compiled else None
        self.reset(z3, self.quat, z3)

    def _rows(self, envs: np.ndarray) -> np.ndarray:
        """Quad rows of the environments ``envs`` (indices)."""
        k = self.per_env
        return (envs[:, None] * k + np.arange(k)).reshape(-1)

    def _sel(self, envs: np.ndarray) -> Any:
        """Rows of ``envs``: a full slice when they are all the environments (no copy)."""
        return slice(None) if len(envs) == self.num_envs else self._rows(envs)

    def reset(self, pos: np.ndarray, quat: np.ndarray, vel: np.ndarray,
              envs: np.ndarray | None = None) -> None:
        """Start from this state (the known take-off state), biases zero, covariance P0; over B
        environments, ``envs`` (indices, default all) are restarted and ``pos``, ``quat``,
        ``vel`` hold their rows only."""
        c = self.config
        envs = self._all if envs is None else np.asarray(envs, dtype=np.int64)
        rows = self._sel(envs)
        m = len(envs) * self.per_env
        self._out = None
        full = len(envs) == self.num_envs
        if self._sync and not full:
            self._desync()
        q = np.array(quat, float).reshape(m, 4)
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        self.pos[rows] = np.array(pos, float).reshape(m, 3)
        self.quat[rows] = q
        self.vel[rows] = np.array(vel, float).reshape(m, 3)
        self._last_gyro[rows] = 0.0
        self._rot[rows] = quat_to_mat(q)
        self._qvec[rows] = (q @ _QVEC).reshape(-1, 4, 3)
        self.imu_bias[rows] = 0.0
        p0 = np.concatenate(
            [
                np.maximum(c.rtk_std**2, 1e-12),
                np.full(3, INIT_VEL_STD**2),
                np.full(3, INIT_ATT_STD**2),
                np.full(3, max(c.gyro_turn_on_bias**2, 1e-12)),
                np.full(3, max(c.accel_turn_on_bias**2, 1e-10)),
            ]
        )
        self.cov[rows] = np.diag(p0)
        self._hist_pos[:, rows] = self.pos[rows]
        self._hist_vel[:, rows] = self.vel[rows]
        self._imu_sum[rows] = 0.0
        self._n_sum[envs] = 0
        self._cov_wf[rows] = 0.0
        self._cov_span[envs] = 0.0
        self._cov_steps[envs] = 0
        for b in envs:
            self._fixes[b].clear()
        if full:
            self._sync = True
            self._k, self._cspan, self._csteps = 0, 0.0, 0

    def _desync(self) -> None:
        """The environments' schedules may differ from now on: per-environment counters."""
        self._n_sum[:], self._cov_span[:], self._cov_steps[:] = self._k, self._cspan, self._csteps
        self._sync = False

    # ---- outputs ----
    @property
    def state(self) -> np.ndarray:
        """[N, 13] at the last IMU tick: pos (world m), quat (wxyz), vel (world m/s), body rate
        (rad/s). Between filter steps the filter state is carried forward with the IMU samples
        since the last step (an output predictor, as in PX4 EKF2); the rate is the last gyro
        sample less the estimated bias. Computed once per tick; do not modify it."""
        if self._out is None:
            if self._only is None:
                self._out = self._output()
            else:  # only these rows: the others keep what they held
                self._only_out[self._only] = self._output(self._only)
                self._out = self._only_out
        return self._out

    @property
    def yaw(self) -> np.ndarray:
        """Estimated heading [N] at the last IMU tick, rad in (-pi, pi]."""
        if self._only is None:
            return quat_yaw(self.state[:, 3:7])
        self._only_yaw[self._only] = quat_yaw(self.state[self._only, 3:7])
        return self._only_yaw

    def yaw_of(self, rows: np.ndarray) -> np.ndarray:
        """Estimated heading of the quads ``rows`` (indices), rad: ``yaw[rows]`` bit for bit
        (numpy's ``arctan2`` gives each element alone what it gives it in a longer array)."""
        fast = _fast_yaw()
        state = self.state
        if fast is None or not (state.flags.c_contiguous and rows.dtype == np.int64):
            return quat_yaw(state[rows, 3:7])
        return fast(state, rows)

    def only_envs(self, envs: np.ndarray | None) -> None:
        """From now on ``state`` and ``yaw`` are computed for the quads of the environments
        ``envs`` (indices) only, the other rows holding stale values, until called with None
        (then every row again). Each row is what the full output gives it, bit for bit: the
        batched step reads no more of the arenas that have ended."""
        self._only = None if envs is None else self._rows(np.asarray(envs, dtype=np.int64))
        self._out = None

    @property
    def gyro_bias(self) -> np.ndarray:
        """[N, 3] estimated gyro bias, rad/s."""
        return self.imu_bias[:, 0:3]

    def _per_quad(self, x: np.ndarray) -> np.ndarray:
        """A per-environment array [B] repeated over each environment's quads [N]."""
        return x if self.per_env == 1 else np.repeat(x, self.per_env)

    def _output(self, rows: Any = slice(None)) -> np.ndarray:
        """The output of the quads ``rows`` (all by default; each row as in the full one)."""
        fast = _fast_predictor()
        if fast is not None:  # one C call; a quad with no sample since its filter step as it is
            k = self._k if self._sync else self._n_sum
            return fast(k, self._dt, _index(rows), self._predictor_arrays(), self.per_env)
        if self._sync:  # one sample count for all: a scalar (the same arithmetic)
            return self._unpredicted(rows) if self._k == 0 else self._predicted(self._k, rows)
        k_env = self._n_sum
        if not k_env.any():
            return self._unpredicted(rows)
        out = self._predicted(self._per_quad(np.maximum(k_env, 1)), rows)
        if not k_env.all():  # environments just reset: no sample since their filter step
            fresh = self._per_quad(k_env == 0)[rows]
            out[fresh] = self._unpredicted(rows)[fresh]
        return out

    def _unpredicted(self, rows: Any) -> np.ndarray:
        """The filter state of the quads ``rows`` as it is (no sample since its last step)."""
        omega = self._last_gyro[rows] - self.imu_bias[rows, 0:3]
        return np.concatenate([self.pos[rows], self.quat[rows], self.vel[rows], omega], axis=1)

    def _predicted(self, k: Any, rows: Any = slice(None)) -> np.ndarray:
        """The filter state carried forward over the ``k`` IMU samples summed since its last
        step (an int, or an int array [N] per quad), and the rates, of the quads ``rows``, in
        numpy (:func:`predicted_numpy`; the compiled predictor is :meth:`_output`'s)."""
        return predicted_numpy(k, self._dt, rows, *self._predictor_arrays())

    def _predictor_arrays(self) -> tuple[np.ndarray, ...]:
        """What the output predictor reads (C-contiguous float64)."""
        return tuple(np.ascontiguousarray(a) for a in (
            self._imu_sum, self.imu_bias, self._rot, self._qvec, self._g, self.pos, self.vel,
            self.quat, self._last_gyro))

    # ---- filter ----
    def update(self, meas: Measurements) -> bool:
        """One IMU tick (always returns True: the output changes every tick). Every
        ``update_every`` ticks a filter step integrates the summed samples and fuses the RTK
        fixes that arrived; with ideal sensors the estimate is the true state at every tick.
        Over B environments only those of ``meas.envs`` (all by default) take the tick."""
        self._out = None
        if meas.truth is not None:
            t = meas.truth
            rows = slice(None) if meas.envs is None else self._sel(np.flatnonzero(meas.envs))
            self.pos[rows], self.quat[rows], self.vel[rows] = t.pos[rows], t.quat[rows], t.vel[rows]
            self._last_gyro[rows] = t.omega[rows]
            return True
        if self._sync:
            tick = meas.tick
            if meas.envs is not None:
                tick = None
            elif type(tick) is not int:
                tick = self._common(tick)
            taken = -1 if meas.rtk is None or tick is None else self._common(meas.rtk_tick)
            if tick is not None and taken is not None:
                return self._update_all(meas, tick, taken)
            self._desync()  # from now on the environments' schedules may differ
        envs = self._all if meas.envs is None else np.flatnonzero(meas.envs)
        rows = self._sel(envs)
        ticks = self._per_env(meas.tick)
        started = envs[ticks[envs] > 0]  # the sample at tick k closes the interval (t_{k-1}, t_k]
        if len(started):
            srows = self._sel(started)
            self._imu_sum[srows] += meas.imu[srows]
            self._n_sum[started] += 1
        self._last_gyro[rows] = meas.imu[rows, 0:3]
        if meas.rtk is not None:
            taken_b = self._per_env(meas.rtk_tick)
            k = self.per_env
            for b in envs[taken_b[envs] >= 0]:
                self._fixes[b].append((meas.rtk[b * k:(b + 1) * k], int(taken_b[b])))
        due = envs[ticks[envs] % self.update_every == 0]
        if not len(due):
            return True
        stepped = due[self._n_sum[due] > 0]
        if len(stepped):
            self._predict(stepped)
        drows = self._sel(due)
        slot = self._per_quad((ticks // self.update_every) % len(self._hist_pos))[drows]
        qrows = np.arange(self.n)[drows]
        self._hist_pos[slot, qrows] = self.pos[drows]
        self._hist_vel[slot, qrows] = self.vel[drows]
        fixing = np.array([b for b in due if self._fixes[b]], dtype=np.int64)
        if len(fixing):
            self._propagate_cov(fixing)
            while len(fixing):
                fix = np.concatenate([self._fixes[b][0][0] for b in fixing])
                tick_f = np.array([self._fixes[b][0][1] for b in fixing])
                self._fuse_rtk(fixing, fix, tick_f, ticks[fixing])
                for b in fixing:
                    self._fixes[b].pop(0)
                fixing = np.array([b for b in fixing if self._fixes[b]], dtype=np.int64)
        self._renew_predictor(drows)
        return True

    def _per_env(self, x: Any) -> np.ndarray:
        """A tick of every environment (an int, or already an int64 array [B]) as [B]."""
        if type(x) is np.ndarray and x.dtype == np.int64 and x.shape == (self.num_envs,):
            return x
        return np.broadcast_to(np.asarray(x, dtype=np.int64), (self.num_envs,))

    def _common(self, x: Any) -> int | None:
        """The one tick of every environment in ``x`` (an int, or [B]), None if they differ."""
        if type(x) is int or np.ndim(x) == 0:
            return int(x)
        first = int(x[0])
        return first if self.num_envs == 1 or bool((x == first).all()) else None

    def _update_all(self, meas: Measurements, tick: int, taken: int) -> bool:
        """:meth:`update` while every environment keeps one schedule (``_sync``): the same
        arithmetic on every row at once, the schedule decided on scalars; a fix (taken at
        ``taken`` >= 0) arrives in every environment at once."""
        if tick > 0:  # the sample at tick k closes the interval (t_{k-1}, t_k]
            self._imu_sum += meas.imu
            self._k += 1
        self._last_gyro[:] = meas.imu[:, 0:3]
        fixes = self._fixes
        if taken >= 0:
            if self.num_envs == 1:
                fixes[0].append((meas.rtk, taken))
            else:
                k = self.per_env
                for b, queue in enumerate(fixes):
                    queue.append((meas.rtk[b * k:(b + 1) * k], taken))
        if tick % self.update_every:
            return True
        if self._k:
            self._predict_all()
        slot = (tick // self.update_every) % len(self._hist_pos)
        self._hist_pos[slot] = self.pos
        self._hist_vel[slot] = self.vel
        if fixes[0]:
            self._propagate_cov_all()
            while fixes[0]:
                if self.num_envs == 1:
                    fix, taken_f = fixes[0].pop(0)
                else:
                    heads = [queue.pop(0) for queue in fixes]
                    fix, taken_f = np.concatenate([h[0] for h in heads]), heads[0][1]
                self._fuse_all(fix, taken_f, tick)
        self._renew_predictor(slice(None))
        return True

    def _renew_predictor(self, rows: Any) -> None:
        """Once per filter step: R(q) and q * (0, e_x|e_y|e_z) of the output predictor, of the
        quads ``rows`` (all: a full slice)."""
        if (fast := self._fast) is not None:
            fast.outputs(_index(rows), self.quat, self._rot, self._qvec)
        elif isinstance(rows, slice):
            self._rot = quat_to_mat(self.quat)
            self._qvec = (self.quat @ _QVEC).reshape(-1, 4, 3)
        else:
            self._rot[rows] = quat_to_mat(self.quat[rows])
            self._qvec[rows] = (self.quat[rows] @ _QVEC).reshape(-1, 4, 3)

    # ---- the compiled filter step (filter_compiled: the numpy arithmetic bit for bit) ----
    def _strapdown_compiled(self, fast: FilterKernels, rows: np.ndarray | None,
                            k: np.ndarray) -> np.ndarray:
        """The strapdown integration of the quads ``rows`` (None: all) over ``k`` [m] samples;
        R(q) of the rows before it."""
        rot, rotation = fast.predict(rows, k, self._dt, self._g, self._imu_sum, self.imu_bias,
                                     self.pos, self.vel, self.quat, self._cov_wf)
        fast.rotate(rows, rotation, self.quat, norm_seq=False)
        return rot

    def _fuse_compiled(self, fast: FilterKernels, rows: np.ndarray | None, age: np.ndarray,
                       residual: np.ndarray) -> None:
        """The RTK fusion of the quads ``rows`` (None: all), fixes ``age`` [m] s old."""
        rotation = fast.fuse(rows, age, self._r_meas, residual, self.cov, self.pos, self.vel,
                             self._hist_pos, self._hist_vel, self.imu_bias)
        fast.rotate(rows, rotation, self.quat, norm_seq=True)

    # ---- the filter step of every environment on one schedule (_sync) ----
    def _predict_all(self) -> None:
        """:meth:`_predict` of every environment at once, the interval a scalar."""
        k, self._k = self._k, 0
        span = k * self._dt
        if (fast := self._fast) is not None:
            rot = self._strapdown_compiled(fast, None, np.full(self.n, float(k)))
        else:
            mean = self._imu_sum / k
            self._imu_sum[:] = 0.0
            mean -= self.imu_bias
            w, f = mean[:, 0:3], mean[:, 3:6]
            rot = quat_to_mat(self.quat)
            w_x = skew(w)
            f_comp = f + (0.5 * span) * (w_x @ f[:, :, None])[:, :, 0]
            acc = (rot @ f_comp[:, :, None])[:, :, 0] + self._g
            self.pos += self.vel * span + (0.5 * span * span) * acc
            self.vel += acc * span
            q = quat_mul(self.quat, rotvec_to_quat(w * span))
            self.quat = q / np.sqrt(np.einsum("ni,ni->n", q, q))[:, None]
            self._cov_wf += mean * span
        self._cspan += span
        self._csteps += 1
        if self._csteps >= self.cov_every:
            self._propagate_cov_all(rot)

    def _propagate_cov_all(self, rot: np.ndarray | None = None) -> None:
        """:meth:`_propagate_cov` of every environment at once (the constant blocks of F dt
        kept while the span stays the same)."""
        span = self._cspan
        if span <= 0.0:
            return
        if (fast := self._fast) is not None:
            fast.propagate(None, np.full(self.n, span), rot, self.quat, self._cov_wf, self.cov,
                           self._q_density)
            self._cspan, self._csteps = 0.0, 0
            return
        if rot is None:
            rot = quat_to_mat(self.quat)
        mean = self._cov_wf / span  # mean rate, then mean specific force
        fdt = self._fdt
        if span != self._fdt_span:  # the constant blocks of F dt
            fdt[:] = 0.0
            fdt[:, 0:3, 3:6] = np.eye(3) * span
            fdt[:, 6:9, 9:12] = -np.eye(3) * span
            self._fdt_span = span
        self.cov = _propagated_cov(fdt, rot, mean, span, self.cov, self._q_density * span)
        self._cov_wf[:] = 0.0
        self._cspan, self._csteps = 0.0, 0

    def _fuse_all(self, fix: np.ndarray, tick: int, now: int) -> None:
        """:meth:`_fuse_rtk` of every environment at once: the fixes ``fix`` [N, 3] taken at
        IMU tick ``tick`` into the estimate at tick ``now``."""
        e, dt = self.update_every, self._dt
        h_tick = (tick // e) * e  # the filter step at or before the fix
        slot = (h_tick // e) % len(self._hist_pos)
        predicted = self._hist_pos[slot] + self._hist_vel[slot] * ((tick - h_tick) * dt)
        age = (now - tick) * dt
        try:
            if (fast := self._fast) is not None:
                self._fuse_compiled(fast, None, np.full(self.n, age), fix - predicted)
                return
            dx, self.cov = _kalman_update(self.cov, age, self._r_meas, fix - predicted)
        except np.linalg.LinAlgError:  # only with a broken (non-finite) state: skip the fix
            if self.num_envs > 1:  # of the broken environments only
                b = self.num_envs
                self._fuse_rtk(self._all, fix, np.full(b, tick), np.full(b, now))
            return
        self.pos += dx[:, 0:3]
        self.vel += dx[:, 3:6]
        self._hist_pos += dx[:, 0:3]
        self._hist_vel += dx[:, 3:6]
        q = quat_mul(self.quat, rotvec_to_quat(dx[:, 6:9]))
        self.quat = q / np.linalg.norm(q, axis=1, keepdims=True)
        self.imu_bias += dx[:, 9:15]

    # ---- the filter step of environments on their own schedules ----
    def _predict(self, envs: np.ndarray) -> None:
        """Strapdown integration over the summed IMU ticks, then covariance propagation."""
        rows = self._sel(envs)
        k = self._per_quad(self._n_sum)[rows][:, None]
        span = k * self._dt
        if (fast := self._fast) is not None:
            k_float = k[:, 0].astype(np.float64)  # a copy (k may be a view of _n_sum)
            self._n_sum[envs] = 0
            rot = self._strapdown_compiled(fast, _index(rows), k_float)
            self._cov_span[envs] += span[:: self.per_env, 0]
            self._count_cov_step(envs, rot)
            return
        mean = self._imu_sum[rows] / k
        self._imu_sum[rows] = 0.0
        self._n_sum[envs] = 0
        mean -= self.imu_bias[rows]
        w, f = mean[:, 0:3], mean[:, 3:6]
        rot = quat_to_mat(self.quat[rows])
        w_x = skew(w)
        # velocity increment in the start frame with the rotation compensation of a
        # constant-rate interval: (f + 1/2 span w x f) span
        f_comp = f + (0.5 * span) * (w_x @ f[:, :, None])[:, :, 0]
        acc = (rot @ f_comp[:, :, None])[:, :, 0] + self._g
        vel = self.vel[rows]
        self.pos[rows] += vel * span + (0.5 * span * span) * acc
        self.vel[rows] += acc * span
        q = quat_mul(self.quat[rows], rotvec_to_quat(w * span))
        self.quat[rows] = q / np.sqrt(np.einsum("ni,ni->n", q, q))[:, None]
        self._cov_wf[rows] += mean * span
        self._cov_span[envs] += span[:: self.per_env, 0]
        self._count_cov_step(envs, rot)

    def _count_cov_step(self, envs: np.ndarray, rot: np.ndarray) -> None:
        """One filter step more since the covariance of ``envs`` was propagated: propagate it
        where they number ``cov_every`` (``rot``: R(q) of the rows before the step)."""
        self._cov_steps[envs] += 1
        full = self._cov_steps[envs] >= self.cov_every
        if full.all():
            self._propagate_cov(envs, rot)
        elif full.any():
            keep = np.repeat(full, self.per_env)
            self._propagate_cov(envs[full], rot[keep])

    def _propagate_cov(self, envs: np.ndarray, rot: np.ndarray | None = None) -> None:
        """Covariance propagation over the filter steps since the last one, with their mean
        specific force and rate and the present attitude (``rot``: the rows of ``envs``)."""
        ok = self._cov_span[envs] > 0.0
        if not ok.all():
            if rot is not None:
                rot = rot[np.repeat(ok, self.per_env)]
            envs = envs[ok]
            if not len(envs):
                return
        rows = self._sel(envs)
        span = self._per_quad(self._cov_span)[rows][:, None, None]
        if (fast := self._fast) is not None:
            fast.propagate(_index(rows), span[:, 0, 0].copy(), rot, self.quat, self._cov_wf,
                           self.cov, self._q_density)
            self._cov_span[envs] = 0.0
            self._cov_steps[envs] = 0
            return
        if rot is None:
            rot = quat_to_mat(self.quat[rows])
        mean = self._cov_wf[rows] / span[:, :, 0]  # mean rate, then mean specific force
        fdt = np.zeros((len(span), 15, 15))  # F dt, the error-state Jacobian times dt
        fdt[:, 0:3, 3:6] = np.eye(3) * span
        fdt[:, 6:9, 9:12] = -np.eye(3) * span
        self.cov[rows] = _propagated_cov(fdt, rot, mean, span, self.cov[rows],
                                         self._q_density * span[:, :, 0])
        self._cov_wf[rows] = 0.0
        self._cov_span[envs] = 0.0
        self._cov_steps[envs] = 0

    def _fuse_rtk(self, envs: np.ndarray, fix: np.ndarray, tick: np.ndarray,
                  now: np.ndarray) -> None:
        """Fuse the fixes ``fix`` (rows of ``envs``) taken at IMU ticks ``tick`` [len(envs)]
        into the estimate at ticks ``now``."""
        try:
            self._fuse_rows(envs, fix, tick, now)
        except np.linalg.LinAlgError:  # only with a broken (non-finite) state: skip that fix
            k = self.per_env
            for j in range(len(envs)):
                with contextlib.suppress(np.linalg.LinAlgError):
                    self._fuse_rows(envs[j:j + 1], fix[j * k:(j + 1) * k], tick[j:j + 1],
                                    now[j:j + 1])

    def _fuse_rows(self, envs: np.ndarray, fix: np.ndarray, tick: np.ndarray,
                   now: np.ndarray) -> None:
        e, dt = self.update_every, self._dt
        rows = self._sel(envs)
        h_tick = (tick // e) * e  # the filter step at or before the fix
        slot = self._per_quad((h_tick // e) % len(self._hist_pos))
        qrows = np.arange(self.n)[rows]
        lead = self._per_quad((tick - h_tick) * dt)[:, None]
        predicted = self._hist_pos[slot, qrows] + self._hist_vel[slot, qrows] * lead
        age = self._per_quad((now - tick) * dt)[:, None, None]
        if (fast := self._fast) is not None:
            self._fuse_compiled(fast, _index(rows), age[:, 0, 0].copy(), fix - predicted)
            return
        dx, self.cov[rows] = _kalman_update(self.cov[rows], age, self._r_meas, fix - predicted)
        self.pos[rows] += dx[:, 0:3]
        self.vel[rows] += dx[:, 3:6]
        self._hist_pos[:, rows] += dx[:, 0:3]
        self._hist_vel[:, rows] += dx[:, 3:6]
        q = quat_mul(self.quat[rows], rotvec_to_quat(dx[:, 6:9]))
        self.quat[rows] = q / np.linalg.norm(q, axis=1, keepdims=True)
        self.imu_bias[rows] += dx[:, 9:15]


def _index(rows: Any) -> np.ndarray | None:
    """Quad rows as C-contiguous int64 indices, or None for a full slice (every quad)."""
    return None if isinstance(rows, slice) else np.ascontiguousarray(rows, dtype=np.int64)


def _propagated_cov(fdt: np.ndarray, rot: np.ndarray, mean: np.ndarray, span: Any,
                    cov: np.ndarray, q_span: np.ndarray) -> np.ndarray:
    """phi P phi^T + Q span over one covariance step, phi = I + F dt + (F dt)^2 / 2.

    ``fdt`` [N, 15, 15] holds F dt's constant blocks; its attitude-dependent blocks are filled
    here from ``rot`` [N, 3, 3] and the step's mean rate and specific force ``mean`` [N, 6]
    over ``span`` s (a number, or [N, 1, 1]); ``q_span`` is the process noise times span.
    """
    fdt[:, 3:6, 6:9] = (rot @ skew(mean[:, 3:6])) * -span
    fdt[:, 3:6, 12:15] = rot * -span
    fdt[:, 6:9, 6:9] = skew(mean[:, 0:3]) * -span
    phi = fdt @ fdt
    phi *= 0.5
    phi += fdt
    phi[:, _I15, _I15] += 1.0
    out = phi @ cov @ phi.transpose(0, 2, 1)
    out[:, _I15, _I15] += q_span
    return out


def _kalman_update(cov: np.ndarray, age: Any, r_meas: np.ndarray, residual: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The error-state correction [N, 15] and the new covariance of an RTK position fix
    ``age`` s old (a number, or [N, 1, 1]): H = [I, -age I, 0, 0, 0], Joseph form
    (I - K H) P (I - K H)^T + K R K^T, which stays symmetric positive definite. Raises
    ``LinAlgError`` for a broken (non-finite) state."""
    pht = cov[:, :, 0:3] - age * cov[:, :, 3:6]  # P H^T
    s = pht[:, 0:3, :] - age * pht[:, 3:6, :] + r_meas  # H P H^T + R
    gain = pht @ np.linalg.inv(s)  # [N, 15, 3]
    dx = np.einsum("nij,nj->ni", gain, residual)
    ikh = np.zeros_like(cov)
    ikh[:, _I15, _I15] = 1.0
    ikh[:, :, 0:3] -= gain
    ikh[:, :, 3:6] += age * gain
    cov = ikh @ cov @ ikh.transpose(0, 2, 1) + gain @ r_meas @ gain.transpose(0, 2, 1)
    return dx, 0.5 * (cov + cov.transpose(0, 2, 1))


class Navigator:
    """Sensors and estimator of N quads beside a MuJoCo simulation.

    Call :meth:`reset` once the initial state is in ``data`` (after ``mj_forward``) and
    :meth:`step` after every ``mj_step``. The IMU samples every ``timing.imu_every`` physics
    steps and the estimate (``state`` [N, 13], ``yaw`` [N]) is renewed at every sample; the
    filter itself steps at ``estimator_rate`` Hz (rounded to a whole number of IMU ticks;
    100 Hz is accurate and cheap, see docs/sensors.md) and the IMU carries its state forward
    in between.

    ``num_envs`` = B > 1: B arenas (``MjData`` of one model) of the reader's N quads each;
    ``data`` is then the sequence of the B ``MjData``, ``state`` is [B x N, 13] (environment
    after environment), :meth:`reset` restarts some environments (``envs``, with one seed
    each) and :meth:`step` advances those that stepped (``envs``). Each environment's
    measurements and estimate are those of a single Navigator with its seed.
    """

    def __init__(
        self,
        config: SensorConfig,
        reader: TruthReader,
        physics_timestep: float,
        seed: Any = 0,
        estimator_rate: float = 100.0,
        num_envs: int = 1,
    ) -> None:
        if not (isinstance(estimator_rate, (int, float)) and estimator_rate > 0):
            raise ValueError(f"estimator_rate={estimator_rate!r}: must be a number > 0 Hz")
        self.config = config
        self.reader = reader
        self.num_envs = num_envs
        if num_envs > 1 and np.ndim(seed) == 0:
            seed = [seed] * num_envs
        self.suite = SensorSuite(config, reader.n, seed, physics_timestep, num_envs=num_envs)
        self.timing = self.suite.timing
        every = max(1, round(1.0 / (estimator_rate * self.timing.imu_dt)))
        cov_every = max(1, round(COV_PERIOD / (every * self.timing.imu_dt)))
        self.estimator = Estimator(
            config, self.timing, reader.n * num_envs, every, cov_every, gravity=reader.gravity,
            num_envs=num_envs,
        )
        self._count = np.zeros(num_envs, dtype=np.int64)
        self._views: ArenaViews | None = None

    @property
    def estimator_dt(self) -> float:
        """Seconds between two estimates."""
        return self.estimator.update_every * self.timing.imu_dt

    def _read(self, data: Any) -> TrueState:
        if self.num_envs == 1 and hasattr(data, "qpos"):
            return self.reader.read(data)
        if isinstance(data, ArenaViews):
            return self.reader.read_many(data)
        if self._views is None or self._views.datas != tuple(data):
            self._views = ArenaViews(self.reader, data)
        return self.reader.read_many(self._views)

    def reset(self, data: Any, seed: Any = None, envs: Any = None) -> None:
        """Restart sensors (new turn-on biases) and estimator from the true state in ``data``
        (of the environments ``envs``, indices, default all; ``seed``: one per environment)."""
        envs = np.arange(self.num_envs) if envs is None else np.atleast_1d(
            np.asarray(envs, dtype=np.int64))
        self.suite.reset(seed, envs)
        truth = self._read(data)
        rows = self.estimator._sel(envs)
        self.estimator.reset(truth.pos[rows], truth.quat[rows], truth.vel[rows], envs)
        mask = None
        if len(envs) < self.num_envs:
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[envs] = True
        self.estimator.update(self.suite.sample(truth, mask))
        self._count[envs] = 0

    def step(self, data: Any, envs: np.ndarray | None = None) -> bool:
        """After one physics step (of the environments where ``envs`` [B] bool, all by
        default); True when the IMU sampled (and the estimate changed)."""
        every = self.timing.imu_every
        if envs is None and every == 1:  # the IMU samples at every physics step
            return self.estimator.update(self.suite.sample(self._read(data)))
        if envs is None:
            self._count += 1
            if every > 1:
                sampled = self._count >= every
                if not sampled.any():
                    return False
                envs = None if sampled.all() else sampled
        else:
            self._count[envs] += 1
            envs = envs & (self._count >= every)
            if not envs.any():
                return False
            if envs.all():
                envs = None
        if envs is None:
            self._count[:] = 0
        else:
            self._count[envs] = 0
        return self.estimator.update(self.suite.sample(self._read(data), envs))

    @property
    def state(self) -> np.ndarray:
        """Estimated [N, 13]: pos, quat wxyz, vel, body rate."""
        return self.estimator.state

    @property
    def yaw(self) -> np.ndarray:
        """Estimated heading [N], rad."""
        return self.estimator.yaw

    def yaw_of(self, rows: np.ndarray) -> np.ndarray:
        """Estimated heading of the quads ``rows`` (indices), rad (:meth:`Estimator.yaw_of`)."""
        return self.estimator.yaw_of(rows)

    def only_envs(self, envs: np.ndarray | None) -> None:
        """``state`` and ``yaw`` of these environments only, until None
        (:meth:`Estimator.only_envs`)."""
        self.estimator.only_envs(envs)


def truth_of(state: TrueState) -> np.ndarray:
    """A :class:`TrueState` as the estimator's [N, 13] layout (for comparisons)."""
    return np.concatenate([state.pos, state.quat, state.vel, state.omega], axis=1)
