"""RTK GNSS and IMU sensor models for N quadrotors, batched over quads (arrays [N, ...]).

Every number is in SI units (m, s, rad, m/s^2); the datasheet source of each default is in the
comment beside it and in docs/sensors.md. MuJoCo no longer applies a sensor's ``noise``
attribute, so noise, bias, rate and latency are all modelled here, seeded with
``np.random.default_rng(seed)``: the same seed and the same true states give identical
measurements.

Time is counted in IMU ticks (integers, no float drift): the IMU samples every
``imu_every`` physics steps, an RTK fix is taken every ``rtk_every`` IMU ticks and delivered
``latency_ticks`` IMU ticks later (a FIFO of delayed fixes). Rates and latency are therefore
quantized to the IMU period (2 ms at 500 Hz), see :class:`SensorTiming`.

Frames: world x, y, z up (MuJoCo); body x forward, z up; quaternions are wxyz, body to world.
The accelerometer measures the specific force in the body frame, ``R^T (a - g)`` (+9.81 m/s^2
on body z at hover); the gyro the angular velocity in the body frame.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import numpy as np

from mamtp_mj.sim3d.noise_compiled import (
    NoiseAdd,
    NoiseBlock,
    compiled_noise_add,
    compiled_noise_block,
)

GRAVITY = 9.80665  # m/s^2, standard gravity: converts the data sheets' g to m/s^2
MUJOCO_GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s^2, MuJoCo's default gravity (the scene's)
DEG = math.pi / 180.0
# CEP (circular error probable, 50 % in a circle) of a circular 2D Gaussian = 1.1774 sigma;
# R50 of a 1D Gaussian (50 % within +-R50) = 0.6745 sigma.
CEP_TO_SIGMA = 1.0 / math.sqrt(2.0 * math.log(2.0))
R50_TO_SIGMA = 1.0 / 0.6744897501960817

class SensorPreset(StrEnum):
    """The sensor presets (:func:`sensor_preset`)."""

    IDEAL = "ideal"  # no noise, no latency: the estimate is the true state
    RTK = "rtk"  # the data sheets' figures (the default)
    DEGRADED = "degraded"  # ten times the white noises and random walks, 50 ms more latency


PRESETS = tuple(p.value for p in SensorPreset)  # their names, for choices and messages


@dataclass(frozen=True)
class SensorConfig:
    """Noise, rate and latency of the RTK GNSS receiver and the IMU, SI units.

    Defaults are the ``rtk`` preset: a u-blox ZED-F9P in RTK fix and a Bosch BMI088 IMU.
    Noise densities are one-sided amplitude spectral densities: a sample's white-noise standard
    deviation is ``density * sqrt(rate)``. Bias random walks are in units/s/sqrt(s)
    (rad/s^2/sqrt(Hz), m/s^3/sqrt(Hz)).
    """

    # ---- RTK GNSS (u-blox ZED-F9P data sheet UBX-17051259, RTK fixed) ----
    rtk_std_horizontal: float = 0.01 * CEP_TO_SIGMA  # m per axis: 0.01 m (+1 ppm) CEP, 8.5 mm
    rtk_std_vertical: float = 0.01 * R50_TO_SIGMA  # m: 0.01 m (+1 ppm) R50 vertical, 14.8 mm
    rtk_rate: float = 10.0  # Hz: F9P navigation rate in RTK, up to 20 Hz; 10 Hz typical
    rtk_latency: float = 0.03  # s: fix time to its arrival, 10 to 50 ms for the F9P over UART
    # ---- IMU (Bosch BMI088 data sheet BST-BMI088-DS001) ----
    imu_rate: float = 500.0  # Hz: sample rate; gyro ODR up to 2000 Hz, accel up to 1600 Hz
    gyro_noise_density: float = 0.014 * DEG  # rad/s/sqrt(Hz): 0.014 deg/s/sqrt(Hz)
    accel_noise_density: float = 175e-6 * GRAVITY  # m/s^2/sqrt(Hz): 175 ug/sqrt(Hz)
    # bias random walk: not in the BMI088 data sheet; the ADIS16448 figures that
    # rotors_simulator and PX4 SITL use for their default IMU, a conservative MEMS value
    gyro_bias_walk: float = 3.8785e-5  # rad/s^2/sqrt(Hz)
    accel_bias_walk: float = 6.0e-3  # m/s^3/sqrt(Hz)
    gyro_turn_on_bias: float = 1.0 * DEG  # rad/s std: BMI088 zero-rate offset +-1 deg/s
    accel_turn_on_bias: float = 20e-3 * GRAVITY  # m/s^2 std: BMI088 zero-g offset +-20 mg

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if not isinstance(value, (int, float)) or isinstance(value, bool):
                raise ValueError(f"SensorConfig.{f.name}={value!r}: must be a number")
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"SensorConfig.{f.name}={value!r}: must be finite and >= 0")
        for name in ("rtk_rate", "imu_rate"):
            if getattr(self, name) <= 0:
                raise ValueError(f"SensorConfig.{name}={getattr(self, name)!r}: must be > 0 Hz")

    @property
    def ideal(self) -> bool:
        """True when every noise, bias and latency is zero: the estimate is the true state."""
        return all(
            getattr(self, f.name) == 0
            for f in dataclasses.fields(self)
            if f.name not in ("rtk_rate", "imu_rate")
        )

    @property
    def rtk_std(self) -> np.ndarray:
        """Standard deviation of an RTK fix per world axis (x, y, z), m, shape [3]."""
        h, v = self.rtk_std_horizontal, self.rtk_std_vertical
        return np.array([h, h, v])

    def replace(self, **changes: Any) -> SensorConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


_NOISE_FIELDS = (
    "rtk_std_horizontal",
    "rtk_std_vertical",
    "gyro_noise_density",
    "accel_noise_density",
    "gyro_bias_walk",
    "accel_bias_walk",
)
_BIAS_FIELDS = ("gyro_turn_on_bias", "accel_turn_on_bias")


def sensor_preset(name: str | SensorPreset) -> SensorConfig:
    """The sensor preset ``"ideal"`` (no noise, no latency), ``"rtk"`` (the data-sheet figures,
    the default) or ``"degraded"`` (ten times every white noise and bias random walk, 50 ms
    more latency; the turn-on biases stay the data sheet's)."""
    if name not in PRESETS:
        raise ValueError(f"sensor preset {name!r}: allowed are {', '.join(PRESETS)}")
    rtk = SensorConfig()
    if name == SensorPreset.RTK:
        return rtk
    if name == SensorPreset.IDEAL:
        return rtk.replace(rtk_latency=0.0, **{f: 0.0 for f in _NOISE_FIELDS + _BIAS_FIELDS})
    changes = {f: 10.0 * getattr(rtk, f) for f in _NOISE_FIELDS}  # DEGRADED
    return rtk.replace(rtk_latency=rtk.rtk_latency + 0.05, **changes)


# ---------------------------------------------------------------------------------------------
# batched quaternion helpers (wxyz, body to world)
# ---------------------------------------------------------------------------------------------
def quat_to_mat(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] of unit quaternions q [N, 4] (wxyz); every entry is a
    quadratic form of q, so R = (q q^T flattened) @ a constant [16, 9] table."""
    return ((q[:, :, None] * q[:, None, :]).reshape(-1, 16) @ _QMAT).reshape(-1, 3, 3)


def _rotation_table() -> np.ndarray:
    """[16, 9]: (q_j q_k) flattened over (j, k) times this gives R(q) flattened row-major."""
    t = np.zeros((4, 4, 3, 3))
    w, x, y, z = range(4)
    # R = (w^2 - |v|^2) I + 2 v v^T + 2 w [v]x
    for i in range(3):
        t[w, w, i, i] += 1.0
        for k in (x, y, z):
            t[k, k, i, i] -= 1.0
    for i in range(3):
        for j in range(3):
            t[1 + i, 1 + j, i, j] += 2.0
    for (i, j, k, sign) in ((0, 1, z, -1), (0, 2, y, 1), (1, 0, z, 1), (1, 2, x, -1),
                            (2, 0, y, -1), (2, 1, x, 1)):  # fmt: skip
        t[w, k, i, j] += sign * 2.0
    return t.reshape(16, 9)


_QMAT = _rotation_table()
_I3 = np.arange(3)
# entries of [v]x: row, column, which component of v, sign
_SKEW_R = np.array([0, 0, 1, 1, 2, 2])
_SKEW_C = np.array([1, 2, 0, 2, 0, 1])
_SKEW_K = np.array([2, 1, 2, 0, 1, 0])
_SKEW_S = np.array([-1.0, 1.0, 1.0, -1.0, -1.0, 1.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton products a * b of quaternions [N, 4] (wxyz)."""
    return (a[:, :, None] * b[:, None, :]).reshape(-1, 16) @ _QMUL


def _hamilton_table() -> np.ndarray:
    """[16, 4]: (a_j b_k) flattened over (j, k) times this gives the product a * b."""
    table = np.zeros((4, 4, 4))
    # (j, k, i, sign): component i of e_j * e_k for the basis 1, i, j, k
    prods = {
        (0, 0): (0, 1), (0, 1): (1, 1), (0, 2): (2, 1), (0, 3): (3, 1),
        (1, 0): (1, 1), (1, 1): (0, -1), (1, 2): (3, 1), (1, 3): (2, -1),
        (2, 0): (2, 1), (2, 1): (3, -1), (2, 2): (0, -1), (2, 3): (1, 1),
        (3, 0): (3, 1), (3, 1): (2, 1), (3, 2): (1, -1), (3, 3): (0, -1),
    }  # fmt: skip
    for (j, k), (i, sign) in prods.items():
        table[j, k, i] = sign
    return table.reshape(16, 4)


_QMUL = _hamilton_table()


def rotvec_to_quat(r: np.ndarray) -> np.ndarray:
    """Unit quaternions [N, 4] of rotation vectors r [N, 3] (axis times angle, rad)."""
    angle = np.sqrt(np.einsum("ni,ni->n", r, r))
    out = np.empty((r.shape[0], 4))
    half = 0.5 * angle
    out[:, 0] = np.cos(half)
    # sin(angle / 2) / angle, 1/2 in the limit (exact in floating point below 1e-12 rad)
    ratio = np.divide(np.sin(half), angle, out=np.full(r.shape[0], 0.5), where=angle > 1e-12)
    out[:, 1:] = r * ratio[:, None]
    return out


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices [N, 3, 3] of vectors v [N, 3]: skew(v) @ u = v x u."""
    out = np.zeros((v.shape[0], 3, 3))
    out[:, _SKEW_R, _SKEW_C] = v[:, _SKEW_K] * _SKEW_S
    return out


def quat_yaw(q: np.ndarray) -> np.ndarray:
    """Heading (yaw about world z, rad in (-pi, pi]) of quaternions [N, 4] (wxyz)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


# ---------------------------------------------------------------------------------------------
# true state and measurements
# ---------------------------------------------------------------------------------------------
@dataclass
class TrueState:
    """The true state of N quads at one instant (read from MjData), SI units.

    pos [N,3] world m; quat [N,4] wxyz body to world; vel [N,3] world m/s;
    omega [N,3] body rad/s; specific_force [N,3] body m/s^2 (``R^T (a - g)``); imu [N,6], when
    given, is omega and specific_force side by side (saves a copy per IMU tick).
    """

    pos: np.ndarray
    quat: np.ndarray
    vel: np.ndarray
    omega: np.ndarray
    specific_force: np.ndarray
    imu: np.ndarray | None = None


@dataclass
class Measurements:
    """What the sensors deliver at one IMU tick.

    imu [N,6]: gyro (body rad/s) then accelerometer (body m/s^2); imu_dt s since the last tick;
    ``rtk`` [N,3] world m when a delayed fix arrives in this tick (else None), taken at IMU tick
    ``rtk_tick``; ``truth`` is the true state itself with ``ideal`` sensors (else None).

    Over ``B`` > 1 environments (a batched :class:`SensorSuite`) ``tick`` and ``rtk_tick`` are
    arrays [B] (``rtk_tick`` -1 where no fix arrived; those rows of ``rtk`` are NaN) and
    ``envs`` [B] bool, when given, says which environments sampled this tick (the others'
    rows are to be ignored).
    """

    tick: Any
    imu: np.ndarray
    imu_dt: float
    rtk: np.ndarray | None = None
    rtk_tick: Any = -1
    truth: TrueState | None = None
    envs: np.ndarray | None = None

    @property
    def gyro(self) -> np.ndarray:
        """[N,3] measured angular rate, body frame, rad/s."""
        return self.imu[:, 0:3]

    @property
    def accel(self) -> np.ndarray:
        """[N,3] measured specific force, body frame, m/s^2."""
        return self.imu[:, 3:6]


@dataclass(frozen=True)
class SensorTiming:
    """Rates and latency quantized to the physics and IMU periods (integers of steps/ticks)."""

    physics_timestep: float
    imu_every: int  # physics steps per IMU tick
    rtk_every: int  # IMU ticks per RTK fix
    latency_ticks: int  # IMU ticks from a fix's sample to its delivery

    @property
    def imu_dt(self) -> float:
        """IMU period, s."""
        return self.imu_every * self.physics_timestep

    @classmethod
    def of(cls, config: SensorConfig, physics_timestep: float) -> SensorTiming:
        """Quantize ``config``'s rates and latency for a physics step of ``physics_timestep`` s."""
        if not (isinstance(physics_timestep, (int, float)) and physics_timestep > 0):
            raise ValueError(f"physics_timestep={physics_timestep!r}: must be a number > 0 s")
        imu_every = max(1, round(1.0 / (config.imu_rate * physics_timestep)))
        imu_dt = imu_every * physics_timestep
        rtk_every = max(1, round(1.0 / (config.rtk_rate * imu_dt)))
        latency_ticks = round(config.rtk_latency / imu_dt)
        return cls(physics_timestep, imu_every, rtk_every, latency_ticks)


@functools.cache
def _noise_block() -> NoiseBlock | None:
    """The compiled noise block, built once per process (None: numpy computes it)."""
    return compiled_noise_block()


@functools.cache
def _noise_add() -> NoiseAdd | None:
    """The compiled noise addition, built once per process (None: numpy adds)."""
    return compiled_noise_add()


class SensorSuite:
    """RTK GNSS and IMU of N quads, seeded; call :meth:`sample` once per IMU tick.

    The IMU adds white noise (``density * sqrt(rate)`` per sample) and a bias that starts at a
    turn-on value drawn at :meth:`reset` and then random-walks. An RTK fix adds white noise to
    the true position and arrives ``latency_ticks`` ticks after it was taken.

    ``num_envs`` = B > 1: B environments of ``n_quads`` quads each (rows ``b * n_quads ...``),
    each with its own seed (``seed``: a sequence of B ints), generators, tick counter and fix
    queue, so that environment b's measurements are those of a single suite seeded
    ``seed[b]``, whatever B and whenever the others were reset (:meth:`reset` ``envs=``).
    While every environment keeps one schedule (reset together, sampled together: always for
    B = 1) the per-environment ticks, noise rows and fix queues advance in step and a sample
    takes a path without masks (``_sync``).
    """

    _BLOCK = 256  # IMU ticks of noise drawn at once (the stream does not depend on call pattern)

    def __init__(
        self, config: SensorConfig, n_quads: int, seed: Any, physics_timestep: float = 0.002,
        num_envs: int = 1,
    ) -> None:
        if not (isinstance(n_quads, int) and n_quads >= 1):
            raise ValueError(f"n_quads={n_quads!r}: must be an int >= 1")
        if not (isinstance(num_envs, int) and num_envs >= 1):
            raise ValueError(f"num_envs={num_envs!r}: must be an int >= 1")
        self.config = config
        self.n = n_quads
        self.num_envs = num_envs
        self.timing = SensorTiming.of(config, physics_timestep)
        b = num_envs
        self.ticks = np.zeros(b, dtype=np.int64)
        self._seeds: list[Any] = [None] * b
        self._rng: list[np.random.Generator] = [np.random.default_rng(0)] * b
        self._rtk_rng: list[np.random.Generator] = [np.random.default_rng(0)] * b
        self._pending: list[deque[tuple[int, int, np.ndarray]]] = [deque() for _ in range(b)]
        self._next_fix = np.full(b, np.iinfo(np.int64).max)  # arrival tick of each queue's head
        self._bias = np.zeros((b, n_quads, 6))  # the bias at the end of the drawn block
        self._bias_block = np.zeros((b, self._BLOCK, n_quads, 6))
        self._block = np.zeros((b, self._BLOCK, n_quads, 6))
        self._row = np.zeros(b, dtype=np.int64)
        self._filled = np.zeros(b, dtype=bool)
        self._envs = np.arange(b)
        # every environment on one schedule: their tick, noise row and next fix arrival are the
        # ints below (written to the arrays when read or when the schedules part, _store)
        self._sync = True
        self._tick, self._srow, self._snext = 0, 0, int(np.iinfo(np.int64).max)
        self.reset(seed)

    @property
    def seed(self) -> Any:
        """The seed (one environment) or the list of seeds, one per environment."""
        return self._seeds[0] if self.num_envs == 1 else list(self._seeds)

    @property
    def tick(self) -> Any:
        """IMU ticks sampled since the reset: an int, or an array [B] over environments."""
        self._store()
        return int(self.ticks[0]) if self.num_envs == 1 else self.ticks.copy()

    def _store(self) -> None:
        """Write the common schedule into the per-environment arrays (while ``_sync``)."""
        if self._sync:
            self.ticks[:], self._row[:], self._next_fix[:] = self._tick, self._srow, self._snext

    def reset(self, seed: Any = None, envs: Any = None) -> None:
        """Restart time at tick 0 and draw new turn-on biases (seed: a new seed, optional; over
        B environments a sequence of seeds, one per environment restarted). ``envs``: the
        environments to restart (indices; default all)."""
        envs = self._envs if envs is None else np.atleast_1d(np.asarray(envs, dtype=np.int64))
        full = len(envs) == self.num_envs
        if not full:
            self._store()
        if seed is not None:
            seeds = [seed] if np.ndim(seed) == 0 else list(seed)
            if len(seeds) != len(envs):
                raise ValueError(f"got {len(seeds)} seeds for {len(envs)} environments")
            for b, s in zip(envs, seeds, strict=True):
                self._seeds[b] = s
        c, n, dt = self.config, self.n, self.timing.imu_dt
        rate = 1.0 / dt
        self._white = np.repeat(
            [c.gyro_noise_density * math.sqrt(rate), c.accel_noise_density * math.sqrt(rate)], 3
        )
        self._walk = np.repeat([c.gyro_bias_walk, c.accel_bias_walk], 3) * math.sqrt(dt)
        self._noisy = not c.ideal
        for b in envs:
            s = self._seeds[b]
            if not (isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 0):
                raise ValueError(f"seed={s!r}: must be an int >= 0")
            rng = np.random.default_rng(s)
            self._rng[b] = rng
            self._bias[b] = np.concatenate(
                [
                    c.gyro_turn_on_bias * rng.standard_normal((n, 3)),
                    c.accel_turn_on_bias * rng.standard_normal((n, 3)),
                ],
                axis=1,
            )
            self._rtk_rng[b] = np.random.default_rng([s, 1])
            self._pending[b].clear()
        self._next_fix[envs] = np.iinfo(np.int64).max
        self._row[envs] = 0
        self._filled[envs] = False
        self.ticks[envs] = 0
        self._sync = full
        self._tick, self._srow, self._snext = 0, 0, int(np.iinfo(np.int64).max)

    @property
    def bias(self) -> np.ndarray:
        """[N,6] the IMU's true bias (gyro rad/s, accel m/s^2) at the last sample (rows of every
        environment)."""
        self._store()
        out = np.where((self._row > 0)[:, None, None],
                       self._bias_block[self._envs, np.maximum(self._row - 1, 0)], self._bias)
        return out.reshape(-1, 6)

    def _refill(self, b: int) -> None:
        """Draw environment ``b``'s next block of IMU noise and bias."""
        z = self._rng[b].standard_normal((self._BLOCK, self.n, 12))
        fill = _noise_block()
        if fill is not None:  # the same arithmetic in one C call (noise_compiled)
            fill(z, self._walk, self._white, self._bias[b], self._bias_block[b], self._block[b])
        else:
            walk = np.cumsum(z[:, :, 6:] * self._walk, axis=0) + self._bias[b]
            self._bias[b] = walk[-1]
            self._bias_block[b] = walk
            self._block[b] = z[:, :, :6] * self._white + walk
        self._row[b] = 0
        self._filled[b] = True

    def _add_noise(self, imu: np.ndarray, which: np.ndarray, envs: np.ndarray | None) -> None:
        """Add this tick's white noise plus bias to ``imu`` [B n, 6] (in place) in the
        environments ``which`` (indices; ``envs`` the same as a [B] mask, or None for all),
        advancing them."""
        need = which[~self._filled[which] | (self._row[which] >= self._BLOCK)]
        for b in need:
            self._refill(int(b))
        row = np.minimum(self._row, self._BLOCK - 1)
        add = _noise_add()
        if add is not None:  # one C call (noise_compiled), the same sums
            add(self._block, row if envs is None else np.where(envs, row, -1), imu)
        else:
            noise = self._block[self._envs, row]
            if envs is None:
                imu += noise.reshape(-1, 6)
            else:
                imu[np.repeat(envs, self.n)] += noise[envs].reshape(-1, 6)
        self._row[which] += 1

    def sample(self, truth: TrueState, envs: np.ndarray | None = None) -> Measurements:
        """Measurements of this IMU tick from the true state now; advances the tick (of the
        environments where ``envs`` [B] bool, all by default)."""
        if self._sync:
            if envs is None:
                return self._sample_all(truth)
            self._store()
            self._sync = False  # from now on the environments' schedules may differ
        tm, n, nb = self.timing, self.n, self.num_envs
        which = self._envs if envs is None else np.flatnonzero(envs)
        ticks = self.ticks.copy()
        self.ticks[which] += 1
        due = ticks % tm.rtk_every == 0
        if envs is not None:
            due &= envs
        if truth.imu is None:
            imu = np.concatenate([truth.omega, truth.specific_force], axis=1)
        else:
            imu = truth.imu.copy()
        if nb == 1:
            tick_out: Any = int(ticks[0])
        else:
            tick_out = ticks
        if not self._noisy:
            rtk = truth.pos.copy() if due.any() else None
            taken = np.where(due, ticks, -1)
            return Measurements(tick_out, imu, tm.imu_dt, rtk,
                                int(taken[0]) if nb == 1 else taken, truth, envs)
        self._add_noise(imu, which, envs)
        std = self.config.rtk_std
        for b in np.flatnonzero(due):
            fix = truth.pos[b * n:(b + 1) * n] + std * self._rtk_rng[b].standard_normal((n, 3))
            q = self._pending[b]
            q.append((int(ticks[b]) + tm.latency_ticks, int(ticks[b]), fix))
            self._next_fix[b] = q[0][0]
        arrive = self._next_fix <= ticks
        if envs is not None:
            arrive &= envs
        if not arrive.any():
            return Measurements(tick_out, imu, tm.imu_dt, envs=envs)
        if nb == 1:
            q = self._pending[0]
            _, taken1, rtk = q.popleft()
            self._next_fix[0] = q[0][0] if q else np.iinfo(np.int64).max
            return Measurements(tick_out, imu, tm.imu_dt, rtk, taken1)
        rtk = np.full((nb * n, 3), np.nan)
        taken = np.full(nb, -1, dtype=np.int64)
        for b in np.flatnonzero(arrive):
            q = self._pending[b]
            _, taken[b], rtk[b * n:(b + 1) * n] = q.popleft()
            self._next_fix[b] = q[0][0] if q else np.iinfo(np.int64).max
        return Measurements(tick_out, imu, tm.imu_dt, rtk, taken, envs=envs)

    def _sample_all(self, truth: TrueState) -> Measurements:
        """:meth:`sample` of every environment while they keep one schedule (``_sync``): the
        same measurements, with the tick, noise row and fix arrival decided once for all."""
        tm, n, nb = self.timing, self.n, self.num_envs
        tick = self._tick
        self._tick = tick + 1
        due = tick % tm.rtk_every == 0
        imu = np.concatenate([truth.omega, truth.specific_force], axis=1) if truth.imu is None \
            else truth.imu.copy()
        tick_out: Any = tick if nb == 1 else np.full(nb, tick, dtype=np.int64)
        if not self._noisy:
            rtk = truth.pos.copy() if due else None
            taken = tick if due else -1
            return Measurements(tick_out, imu, tm.imu_dt, rtk,
                                taken if nb == 1 else np.full(nb, taken, dtype=np.int64), truth)
        row = self._srow
        if row >= self._BLOCK or not self._filled[0]:
            for b in range(nb):
                self._refill(b)
            row = 0
        self._srow = row + 1
        add = _noise_add()
        if add is not None:  # one C call (noise_compiled), the same sums
            add(self._block, np.full(nb, row, dtype=np.int64), imu)
        else:
            imu += self._block[0, row] if nb == 1 else self._block[:, row].reshape(-1, 6)
        if due:
            std = self.config.rtk_std
            for b, q in enumerate(self._pending):
                fix = truth.pos[b * n:(b + 1) * n] + std * self._rtk_rng[b].standard_normal((n, 3))
                q.append((tick + tm.latency_ticks, tick, fix))
            self._snext = self._pending[0][0][0]
        if self._snext > tick:
            return Measurements(tick_out, imu, tm.imu_dt)
        heads = [q.popleft() for q in self._pending]
        q = self._pending[0]
        self._snext = q[0][0] if q else int(np.iinfo(np.int64).max)
        taken = heads[0][1]
        if nb == 1:
            return Measurements(tick_out, imu, tm.imu_dt, heads[0][2], taken)
        return Measurements(tick_out, imu, tm.imu_dt, np.concatenate([h[2] for h in heads]),
                            np.full(nb, taken, dtype=np.int64))


# ---------------------------------------------------------------------------------------------
# reading the true state from MuJoCo
# ---------------------------------------------------------------------------------------------
class TruthReader:
    """Reads the :class:`TrueState` of N free-flying quads from ``MjData`` with a few fancy
    indexings (no Python loop over quads).

    qpos_adr, qvel_adr: [N] addresses of each quad's free joint; body_ids: [N] body ids.
    gyro_adr, accel_adr: optional [N] ``sensordata`` addresses of MuJoCo gyro/accelerometer
    sensors at the IMU site; without them the gyro is the free joint's angular velocity (body
    frame) and the specific force is ``R^T (qacc_lin - g)`` (``qacc`` of the last step).
    gravity: the model's gravity vector (m/s^2), which the estimator also uses.
    """

    def __init__(
        self,
        qpos_adr: np.ndarray,
        qvel_adr: np.ndarray,
        body_ids: np.ndarray,
        gyro_adr: np.ndarray | None = None,
        accel_adr: np.ndarray | None = None,
        gravity: np.ndarray = MUJOCO_GRAVITY,
    ) -> None:
        qpos_adr, qvel_adr = np.asarray(qpos_adr, int), np.asarray(qvel_adr, int)
        self.n = len(qpos_adr)
        self._qpos = qpos_adr[:, None] + np.arange(7)
        self._qvel = qvel_adr[:, None] + np.arange(6)
        self._body = np.asarray(body_ids, int)
        self._gyro = None if gyro_adr is None else np.asarray(gyro_adr, int)[:, None] + np.arange(3)
        self._accel = (
            None if accel_adr is None else np.asarray(accel_adr, int)[:, None] + np.arange(3)
        )
        self.gravity = np.array(gravity, float).reshape(3)
        self._imu = None
        if self._gyro is not None and self._accel is not None:
            self._imu = np.concatenate([self._gyro, self._accel], axis=1)

    @classmethod
    def from_scene(cls, scene: Any, use_sensors: bool = True) -> TruthReader:
        """Reader for every quad of a ``mamtp_mj.sim3d.scene.Scene`` (its ``quads`` index maps); with
        ``use_sensors`` the gyro and specific force come from the MuJoCo IMU sensors."""
        quads = scene.quads
        return cls(
            [q.qpos_adr for q in quads],
            [q.qvel_adr for q in quads],
            [q.body_id for q in quads],
            [q.gyro_adr for q in quads] if use_sensors else None,
            [q.accel_adr for q in quads] if use_sensors else None,
            scene.model.opt.gravity,
        )

    def read(self, data: Any) -> TrueState:
        """The true state now (``accel`` from the last step's dynamics)."""
        qpos = data.qpos[self._qpos]
        qvel = data.qvel[self._qvel]
        imu = None
        if self._imu is not None:
            imu = data.sensordata[self._imu]
            omega, sf = imu[:, 0:3], imu[:, 3:6]
        else:
            omega = qvel[:, 3:6]
            rot = data.xmat[self._body].reshape(-1, 3, 3)
            acc = data.qacc[self._qvel[:, :3]] - self.gravity
            sf = np.einsum("nji,nj->ni", rot, acc)
        return TrueState(qpos[:, 0:3], qpos[:, 3:7], qvel[:, 0:3], omega, sf, imu)


    def read_many(self, datas: Any) -> TrueState | ArenasTruth:
        """The true state of B arenas (a :class:`ArenaViews` of their ``MjData``) as one
        TrueState of B x N rows, environment after environment; each row's values are those
        :meth:`read` gives for its own ``MjData``."""
        if not isinstance(datas, ArenaViews):
            datas = ArenaViews(self, datas)
        if datas.imu_idx is not None:
            return ArenasTruth(datas)
        qpos = np.concatenate(datas.qpos)[datas.qpos_idx]
        qvel = np.concatenate(datas.qvel)[datas.qvel_idx]
        imu = None
        if datas.imu_idx is not None:
            imu = np.concatenate(datas.sensordata)[datas.imu_idx]
            omega, sf = imu[:, 0:3], imu[:, 3:6]
        else:
            omega = qvel[:, 3:6]
            rot = np.concatenate(datas.xmat)[datas.body_idx].reshape(-1, 3, 3)
            acc = np.concatenate(datas.qacc)[datas.qvel_idx[:, :3]] - self.gravity
            sf = np.einsum("nji,nj->ni", rot, acc)
        return TrueState(qpos[:, 0:3], qpos[:, 3:7], qvel[:, 0:3], omega, sf, imu)


class ArenasTruth:
    """The :class:`TrueState` of B arenas (an :class:`ArenaViews`) with MuJoCo's IMU sensors:
    the IMU rows read at once, the positions, attitudes and velocities on first use (most
    physics steps need only the IMU: the RTK fixes come at 10 Hz). Read it before the next
    physics step: a later first use would read the later state."""

    __slots__ = ("_views", "imu", "omega", "specific_force", "_qpos", "_qvel")

    def __init__(self, views: ArenaViews) -> None:
        self._views = views
        rows = views.sensor_rows
        self.imu = (np.concatenate(views.sensordata) if rows is None else rows.reshape(-1))[
            views.imu_idx]
        self.omega, self.specific_force = self.imu[:, 0:3], self.imu[:, 3:6]
        self._qpos: np.ndarray | None = None
        self._qvel: np.ndarray | None = None

    def _positions(self) -> np.ndarray:
        if self._qpos is None:
            self._qpos = np.concatenate(self._views.qpos)[self._views.qpos_idx]
        return self._qpos

    @property
    def pos(self) -> np.ndarray:
        return self._positions()[:, 0:3]

    @property
    def quat(self) -> np.ndarray:
        return self._positions()[:, 3:7]

    @property
    def vel(self) -> np.ndarray:
        if self._qvel is None:
            self._qvel = np.concatenate(self._views.qvel)[self._views.qvel_idx]
        return self._qvel[:, 0:3]


class ArenaViews:
    """The arrays of B ``MjData`` of one model that :meth:`TruthReader.read_many` reads (views,
    taken once: MuJoCo never reallocates them) and the indices of every quad's entries in their
    concatenation, so that reading B arenas costs a few numpy calls, not a few per arena.
    ``sensor_rows`` [B, nsensordata], where its owner keeps it equal to every arena's
    ``sensordata`` (a physics loop that copies them, ``mamtp_mj.sim3d.stepping``), is read in
    place of their concatenation."""

    def __init__(self, reader: TruthReader, datas: Any) -> None:
        self.sensor_rows: np.ndarray | None = None
        self.datas = tuple(datas)
        self.qpos = [d.qpos for d in self.datas]
        self.qvel = [d.qvel for d in self.datas]
        self.sensordata = [d.sensordata for d in self.datas]
        self.xmat = [d.xmat.reshape(-1) for d in self.datas]
        self.qacc = [d.qacc for d in self.datas]
        nq, nv = len(self.qpos[0]), len(self.qvel[0])
        ns, nb = len(self.sensordata[0]), len(self.xmat[0])
        offs = np.arange(len(self.datas))[:, None, None]
        self.qpos_idx = (reader._qpos[None] + offs * nq).reshape(-1, 7)
        self.qvel_idx = (reader._qvel[None] + offs * nv).reshape(-1, 6)
        self.imu_idx = None if reader._imu is None else (reader._imu[None] + offs * ns).reshape(-1, 6)
        body = (reader._body[:, None] * 9 + np.arange(9))[None] + offs * nb
        self.body_idx = body.reshape(-1, 9)
