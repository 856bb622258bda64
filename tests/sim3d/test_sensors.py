"""RTK GNSS / IMU sensor models, the EKF and the MuJoCo benchmark (mamtp_mj.sim3d.sensors, .estimator,
.bench_mujoco). The flight tests fly three quads along a scripted figure-8 at 1.3 m/s in MuJoCo
(a PD force and torque through ``xfrc_applied``, yaw along the velocity) and bound the
estimate's errors by figures derived from the configured noise (docs/sensors.md, "Test
bounds")."""

from __future__ import annotations

import math
from functools import cache

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp.bench.mujoco import bench_mujoco
from mamtp_mj.rules.motion import wrap_angle
from mamtp_mj.sim3d.estimator import Estimator, Navigator, truth_of
from mamtp_mj.sim3d.scene import build_scene
from mamtp_mj.sim3d.sensors import (
    PRESETS,
    SensorConfig,
    SensorSuite,
    SensorTiming,
    TrueState,
    TruthReader,
    quat_mul,
    quat_to_mat,
    quat_yaw,
    rotvec_to_quat,
    sensor_preset,
)

NOISE = (
    "rtk_std_horizontal",
    "rtk_std_vertical",
    "gyro_noise_density",
    "accel_noise_density",
    "gyro_bias_walk",
    "accel_bias_walk",
)

unit_quats = st.lists(st.floats(-1, 1), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1
)


def _hover_truth(n: int, pos: np.ndarray | None = None) -> TrueState:
    """N quads at rest, level, yaw 0 (specific force +g on body z)."""
    pos = np.zeros((n, 3)) if pos is None else pos
    quat = np.tile([1.0, 0, 0, 0], (n, 1))
    sf = np.tile([0.0, 0.0, 9.81], (n, 1))
    return TrueState(pos, quat, np.zeros((n, 3)), np.zeros((n, 3)), sf)


# ---------------------------------------------------------------------------------------------
# config and presets
# ---------------------------------------------------------------------------------------------
def test_presets_are_the_datasheet_figures_scaled():
    rtk, ideal, bad = (sensor_preset(p) for p in ("rtk", "ideal", "degraded"))
    assert rtk == SensorConfig()
    assert ideal.ideal and not rtk.ideal and not bad.ideal
    assert ideal.rtk_latency == 0.0 and ideal.gyro_turn_on_bias == 0.0
    for name in NOISE:
        assert getattr(bad, name) == pytest.approx(10.0 * getattr(rtk, name))
    assert bad.rtk_latency == pytest.approx(rtk.rtk_latency + 0.05)
    assert bad.gyro_turn_on_bias == rtk.gyro_turn_on_bias
    # BMI088 figures in SI units
    assert rtk.gyro_noise_density == pytest.approx(0.014 * math.pi / 180)
    assert rtk.accel_noise_density == pytest.approx(175e-6 * 9.80665)
    assert 10.0 <= rtk.rtk_rate <= 20.0 and 0.01 <= rtk.rtk_latency <= 0.05


def test_rtk_std_reproduces_the_cep_and_r50():
    rtk = sensor_preset("rtk")
    # 2D Gaussian: P(r < CEP) = 1 - exp(-CEP^2 / (2 s^2)) = 1/2; 1D: P(|z| < R50) = 1/2
    assert 1 - math.exp(-(0.01**2) / (2 * rtk.rtk_std_horizontal**2)) == pytest.approx(0.5)
    assert math.erf(0.01 / (rtk.rtk_std_vertical * math.sqrt(2))) == pytest.approx(0.5)


def test_unknown_preset_names_the_allowed_ones():
    with pytest.raises(ValueError, match="ideal, rtk, degraded"):
        sensor_preset("gps")
    assert PRESETS == ("ideal", "rtk", "degraded")


@pytest.mark.parametrize("value", [-1.0, math.nan, math.inf, True, "1"])
@pytest.mark.parametrize("field", ["rtk_std_horizontal", "rtk_latency", "imu_rate"])
def test_bad_config_values_raise_one_line(field, value):
    with pytest.raises(ValueError, match=field) as err:
        SensorConfig().replace(**{field: value})
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("field", ["rtk_rate", "imu_rate"])
def test_zero_rate_raises(field):
    with pytest.raises(ValueError, match=field):
        SensorConfig().replace(**{field: 0.0})


def test_timing_is_quantized_to_the_imu_period():
    t = SensorTiming.of(sensor_preset("rtk"), 0.002)
    assert (t.imu_every, t.rtk_every, t.latency_ticks) == (1, 50, 15)
    t = SensorTiming.of(sensor_preset("degraded").replace(imu_rate=250.0, rtk_rate=25.0), 0.002)
    assert (t.imu_every, t.rtk_every, t.latency_ticks) == (2, 10, 20)
    assert t.imu_dt == pytest.approx(0.004)
    with pytest.raises(ValueError, match="physics_timestep"):
        SensorTiming.of(SensorConfig(), 0.0)
    with pytest.raises(ValueError, match="n_quads"):
        SensorSuite(SensorConfig(), 0, seed=0)
    with pytest.raises(ValueError, match="seed"):
        SensorSuite(SensorConfig(), 1, seed=None)


# ---------------------------------------------------------------------------------------------
# quaternion helpers against MuJoCo's own
# ---------------------------------------------------------------------------------------------
@given(unit_quats, unit_quats)
def test_quaternion_helpers_match_mujoco(a, b):
    a, b = np.array(a) / np.linalg.norm(a), np.array(b) / np.linalg.norm(b)
    mat, prod = np.zeros(9), np.zeros(4)
    mujoco.mju_quat2Mat(mat, a)
    mujoco.mju_mulQuat(prod, a, b)
    np.testing.assert_allclose(quat_to_mat(a[None])[0], mat.reshape(3, 3), atol=1e-12)
    np.testing.assert_allclose(quat_mul(a[None], b[None])[0], prod, atol=1e-12)


@given(st.lists(st.floats(-4, 4), min_size=3, max_size=3), st.floats(1e-14, 1.0))
def test_rotvec_to_quat_matches_mujoco(v, scale):
    r = np.array(v) * scale
    angle = np.linalg.norm(r)
    expected = np.array([1.0, 0, 0, 0])
    if angle > 0:
        mujoco.mju_axisAngle2Quat(expected, r / angle, angle)
    np.testing.assert_allclose(rotvec_to_quat(r[None])[0], expected, atol=1e-12)


@given(st.floats(-math.pi + 1e-6, math.pi))
def test_yaw_of_a_heading_quaternion(yaw):
    q = np.array([[math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)]])
    assert quat_yaw(q)[0] == pytest.approx(yaw, abs=1e-12)


# ---------------------------------------------------------------------------------------------
# the sensor suite
# ---------------------------------------------------------------------------------------------
def _run_suite(config, n, seed, ticks, truth_of_tick):
    suite = SensorSuite(config, n, seed)
    return [suite.sample(truth_of_tick(k)) for k in range(ticks)]


@settings(max_examples=15, deadline=None)
@given(st.integers(0, 2**31), st.integers(1, 5), st.sampled_from(PRESETS))
def test_same_seed_same_measurements(seed, n, preset):
    config = sensor_preset(preset)
    rng = np.random.default_rng(seed)
    truths = [_hover_truth(n, rng.normal(size=(n, 3))) for _ in range(120)]
    a = _run_suite(config, n, seed, 120, truths.__getitem__)
    b = _run_suite(config, n, seed, 120, truths.__getitem__)
    c = _run_suite(config, n, seed + 1, 120, truths.__getitem__)
    for x, y in zip(a, b, strict=True):
        assert np.array_equal(x.imu, y.imu) and x.rtk_tick == y.rtk_tick
        assert (x.rtk is None and y.rtk is None) or np.array_equal(x.rtk, y.rtk)
    same = all(np.array_equal(x.imu, z.imu) for x, z in zip(a, c, strict=True))
    assert same == config.ideal


def test_ideal_sensors_measure_the_truth_at_once():
    truth = [_hover_truth(2, np.full((2, 3), float(k))) for k in range(101)]
    meas = _run_suite(sensor_preset("ideal"), 2, 0, 101, truth.__getitem__)
    for k, m in enumerate(meas):
        assert m.truth is truth[k]
        assert np.array_equal(m.gyro, truth[k].omega) and np.array_equal(
            m.accel, truth[k].specific_force
        )
        if k % 50 == 0:
            assert np.array_equal(m.rtk, truth[k].pos) and m.rtk_tick == k
        else:
            assert m.rtk is None


@settings(max_examples=20, deadline=None)
@given(st.integers(1, 40), st.sampled_from([5.0, 10.0, 20.0, 50.0]))
def test_rtk_fix_arrives_latency_late_with_the_position_of_its_sample(latency_ticks, rate):
    config = sensor_preset("ideal").replace(rtk_latency=latency_ticks * 0.002, rtk_rate=rate)
    assert not config.ideal  # a latency makes it a real (noiseless) sensor
    every = round(500 / rate)
    ticks = 3 * every + latency_ticks + 1
    truth = [_hover_truth(1, np.array([[k, 2.0 * k, -k]], float)) for k in range(ticks)]
    meas = _run_suite(config, 1, 0, ticks, truth.__getitem__)
    arrivals = [(m.tick, m.rtk_tick, m.rtk) for m in meas if m.rtk is not None]
    assert [t for t, _, _ in arrivals] == [
        s + latency_ticks for s in range(0, ticks, every) if s + latency_ticks < ticks
    ]
    for tick, taken, fix in arrivals:
        assert tick - taken == latency_ticks
        assert np.array_equal(fix, truth[taken].pos)


def test_imu_white_noise_is_density_times_root_rate():
    c = sensor_preset("ideal").replace(
        rtk_latency=0.01, gyro_noise_density=0.014 * math.pi / 180, accel_noise_density=1.7e-3
    )
    n, ticks = 400, 200
    truth = _hover_truth(n)
    meas = _run_suite(c, n, 3, ticks, lambda k: truth)
    imu = np.stack([m.imu for m in meas])  # [T, N, 6]
    err = imu - np.concatenate([truth.omega, truth.specific_force], axis=1)
    std = err.reshape(-1, 6).std(axis=0)
    # 80,000 samples per axis: the sample std is within 1 % of the truth (about 4 sigma)
    np.testing.assert_allclose(std[:3], c.gyro_noise_density * math.sqrt(500), rtol=0.01)
    np.testing.assert_allclose(std[3:], c.accel_noise_density * math.sqrt(500), rtol=0.01)


@pytest.mark.slow
def test_bias_turn_on_and_random_walk_statistics():
    c = sensor_preset("ideal").replace(
        rtk_latency=0.01, gyro_turn_on_bias=0.01, accel_turn_on_bias=0.2,
        gyro_bias_walk=1e-3, accel_bias_walk=1e-2,
    )  # fmt: skip
    n, ticks = 4000, 300
    suite = SensorSuite(c, n, 11)
    start = suite.bias.copy()
    truth = _hover_truth(n)
    meas = [suite.sample(truth) for _ in range(ticks)]
    np.testing.assert_allclose(start.std(axis=0), [0.01] * 3 + [0.2] * 3, rtol=0.03)
    walked = suite.bias - start  # one random-walk step per sample
    expect = np.array([1e-3] * 3 + [1e-2] * 3) * math.sqrt(ticks * 0.002)
    np.testing.assert_allclose(walked.std(axis=0), expect, rtol=0.05)
    # noiseless white part: each measurement is truth + the bias of its tick
    last = meas[-1].imu - np.concatenate([truth.omega, truth.specific_force], axis=1)
    np.testing.assert_allclose(last, suite.bias, atol=1e-15)


def test_truth_reader_frames_match_mujoco_sensors():
    scene = build_scene(1, 1)
    model, data = scene.model, scene.make_data()
    scene.place(data, np.array([[0.0, 0.0]]), np.array([0.7]), np.array([[2.0, 0.0]]), 1.5)
    data.qvel[scene.qvel_idx[0]] = [0.3, -0.2, 0.1, 0.5, -0.4, 1.2]
    data.xfrc_applied[scene.quads[0].frame_body_id] = [0.4, 0.1, 3.0, 0.01, -0.02, 0.005]
    with_sensors, from_qacc = TruthReader.from_scene(scene), TruthReader.from_scene(scene, False)
    for _ in range(50):
        mujoco.mj_step(model, data)
    a, b = with_sensors.read(data), from_qacc.read(data)
    # both read the dynamics of the last step in the body frame (IMU site at the body origin)
    np.testing.assert_allclose(a.specific_force, b.specific_force, atol=1e-9)
    assert np.array_equal(a.pos, b.pos) and np.array_equal(a.quat, b.quat)
    # at hover the accelerometer reads +g on body z
    data.xfrc_applied[:] = 0.0
    scene.place(data, np.array([[0.0, 0.0]]), np.array([0.7]), np.array([[2.0, 0.0]]), 1.5)
    mujoco.mj_step(model, data)
    np.testing.assert_allclose(
        with_sensors.read(data).specific_force, [[0, 0, 9.81]] * 2, atol=1e-6
    )


# ---------------------------------------------------------------------------------------------
# the estimator in MuJoCo flight
# ---------------------------------------------------------------------------------------------
A, Z, SPEED = 2.5, 1.5, 1.3  # figure-8 x = A sin(th), y = A/2 sin(2 th) at 1.3 m/s, 1.5 m up
TAU = 1.0  # s: the shortest window of RTK fixes the IMU-aided filter averages over (bounds)
_TH = np.linspace(0.0, 2 * math.pi, 20001)
_T = np.concatenate([[0.0], np.cumsum(np.diff(_TH) * 0.5 * (
    np.hypot(np.cos(_TH[1:]), np.cos(2 * _TH[1:])) + np.hypot(np.cos(_TH[:-1]), np.cos(2 * _TH[:-1]))
))]) * A / SPEED  # fmt: skip
PERIOD = float(_T[-1])  # s per loop (about 14 s)


def _reference(t: np.ndarray):
    """Position, velocity, acceleration [len(t), 3] of the constant-speed figure-8 at times t."""
    th = np.interp(np.mod(t, PERIOD), _T, _TH)
    d1 = A * np.stack([np.cos(th), np.cos(2 * th)], axis=1)  # dp/dth
    d2 = A * np.stack([-np.sin(th), -2 * np.sin(2 * th)], axis=1)
    g = np.linalg.norm(d1, axis=1)
    th_dot = SPEED / g
    th_ddot = -(SPEED**2) * np.einsum("ni,ni->n", d1, d2) / g**4
    zero = np.zeros((len(th), 1))
    p = np.concatenate([A * np.stack([np.sin(th), 0.5 * np.sin(2 * th)], 1), zero + Z], axis=1)
    v = np.concatenate([d1 * th_dot[:, None], zero], axis=1)
    acc = np.concatenate([d2 * th_dot[:, None] ** 2 + d1 * th_ddot[:, None], zero], axis=1)
    return p, v, acc


@cache
def _fly(config: SensorConfig, seconds: float, seed: int = 0):
    """Fly 3 quads (phase-shifted figure-8s 6 m apart, yaw along the velocity) and return the
    error at every filter step: pos [T,N,3], vel [T,N,3], yaw [T,N], the filter's predicted
    std of pos, vel, yaw [T,N,3], the states (est, truth [T,N,13]), the navigator."""
    scene = build_scene(2, 1)
    model, data = scene.model, scene.make_data()
    n = scene.n_quads
    centre = np.array([[0.0, 6.0 * (k - 1), 0.0] for k in range(n)])
    phase = np.arange(n) * (PERIOD / n)
    qi, vi, fb = scene.qpos_idx, scene.qvel_idx, np.array([q.frame_body_id for q in scene.quads])
    p, v, _ = _reference(phase)
    yaw0 = np.arctan2(v[:, 1], v[:, 0])
    data.qpos[qi[:, :3]] = p + centre
    data.qpos[qi[:, 3:]] = np.stack([np.cos(yaw0 / 2), 0 * yaw0, 0 * yaw0, np.sin(yaw0 / 2)], 1)
    data.qvel[vi[:, :3]] = v
    mujoco.mj_forward(model, data)
    reader = TruthReader.from_scene(scene)
    nav = Navigator(config, reader, model.opt.timestep, seed)
    nav.reset(data)
    mass, inertia = scene.quad_mass, model.body_inertia[scene.body_ids[0]]
    k_att, k_rate = inertia * 400.0, inertia * 40.0  # attitude loop at 20 rad/s, damping 1
    up = np.array([0.0, 0.0, scene.gravity])
    rows = []
    for _ in range(round(seconds / model.opt.timestep)):
        p_d, v_d, a_d = _reference(data.time + phase)
        thrust = (
            a_d
            + 4.0 * (p_d + centre - data.qpos[qi[:, :3]])
            + 4.0 * (v_d - data.qvel[vi[:, :3]])
            + up
        )
        z_b = thrust / np.linalg.norm(thrust, axis=1, keepdims=True)
        heading = np.arctan2(v_d[:, 1], v_d[:, 0])
        x_c = np.stack([np.cos(heading), np.sin(heading), 0 * heading], axis=1)
        y_b = np.cross(z_b, x_c)
        y_b /= np.linalg.norm(y_b, axis=1, keepdims=True)
        r_d = np.stack([np.cross(y_b, z_b), y_b, z_b], axis=2)
        r = data.xmat[fb].reshape(n, 3, 3)
        e = r_d.transpose(0, 2, 1) @ r - r.transpose(0, 2, 1) @ r_d
        e_r = 0.5 * np.stack([e[:, 2, 1], e[:, 0, 2], e[:, 1, 0]], axis=1)
        torque = -k_att * e_r - k_rate * data.qvel[vi[:, 3:]]
        data.xfrc_applied[fb, :3] = mass * thrust
        data.xfrc_applied[fb, 3:] = np.einsum("nij,nj->ni", r, torque)
        mujoco.mj_step(model, data)
        if nav.step(data):
            truth = reader.read(data)
            cov = nav.estimator.cov
            rows.append(
                (nav.state, truth_of(truth), wrap_angle(nav.yaw - quat_yaw(truth.quat)),
                 np.sqrt(np.stack([np.einsum("nii->n", cov[:, 0:3, 0:3]),
                                   np.einsum("nii->n", cov[:, 3:6, 3:6]), cov[:, 8, 8]], 1)))
            )  # fmt: skip
    est = np.stack([r[0] for r in rows])
    true = np.stack([r[1] for r in rows])
    return {
        "pos": est[..., 0:3] - true[..., 0:3],
        "vel": est[..., 7:10] - true[..., 7:10],
        "yaw": np.stack([r[2] for r in rows]),
        "std": np.stack([r[3] for r in rows]),
        "est": est,
        "true": true,
        "nav": nav,
    }


def _rms(x: np.ndarray, vector: bool = True) -> float:
    return float(np.sqrt(np.mean(np.sum(x**2, axis=-1) if vector else x**2)))


def _bounds(config: SensorConfig) -> dict[str, float]:
    """Error bounds from the configured noise (docs/sensors.md, "Test bounds")."""
    sigma = float(np.linalg.norm(config.rtk_std))  # 3D std of one fix
    sigma_h = math.sqrt(2.0) * config.rtk_std_horizontal  # 2D std of one fix
    m = config.rtk_rate * TAU  # fixes in the averaging window
    # least-squares slope of m fixes 1/rate apart: std sigma * rate * sqrt(12 / (m (m^2 - 1)))
    vel = sigma * config.rtk_rate * math.sqrt(12.0 / (m * (m * m - 1.0)))
    t = np.linspace(0.0, PERIOD, 2001)
    accel_h = float(np.mean(np.linalg.norm(_reference(t)[2], axis=1)))
    # a heading error psi shifts the horizontal acceleration by accel_h psi; over TAU it moves
    # the position by accel_h psi TAU^2 / 2, seen against sigma_h / sqrt(m)
    heading = 2.0 * sigma_h / (math.sqrt(m) * accel_h * TAU**2)
    return {"pos": 2.0 * sigma, "vel": 2.0 * vel, "yaw": 2.0 * heading}


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["rtk", "degraded"])
def test_flight_errors_within_bounds_from_the_noise(preset):
    config = sensor_preset(preset)
    out, bound = _fly(config, 60.0), _bounds(config)
    pos, vel, yaw = _rms(out["pos"]), _rms(out["vel"]), _rms(out["yaw"], vector=False)
    assert pos <= bound["pos"], (pos, bound)
    assert vel <= bound["vel"], (vel, bound)
    assert yaw <= bound["yaw"], (yaw, bound)
    # the filter knows its accuracy: errors within twice its own predicted standard deviation
    std = out["std"]
    assert pos <= 2.0 * _rms(std[..., 0], vector=False)
    assert vel <= 2.0 * _rms(std[..., 1], vector=False)
    assert yaw <= 2.0 * _rms(std[..., 2], vector=False)
    # the gyro's turn-on bias is learnt, quaternions stay unit, the flight went at 1.2-1.4 m/s
    nav = out["nav"]
    err = nav.estimator.gyro_bias - nav.suite.bias[:, 0:3]
    assert _rms(err) <= 0.2 * config.gyro_turn_on_bias * math.sqrt(3.0)
    np.testing.assert_allclose(np.linalg.norm(out["est"][..., 3:7], axis=-1), 1.0, atol=1e-9)
    speed = np.linalg.norm(out["true"][len(out["true"]) // 10 :, :, 7:10], axis=-1)
    assert speed.min() >= 1.2 and speed.max() <= 1.4


@pytest.mark.slow
def test_latency_is_compensated_at_flight_speed():
    # 80 ms late fixes at up to 1.4 m/s lag by up to 11 cm, 6 times the fix noise, if ignored
    config = sensor_preset("rtk").replace(rtk_latency=0.08)
    out = _fly(config, 20.0)
    assert _rms(out["pos"]) <= _bounds(config)["pos"]


@pytest.mark.slow
def test_ideal_sensors_give_the_true_state():
    out = _fly(sensor_preset("ideal"), 3.0)
    assert np.array_equal(out["est"], out["true"])
    assert np.all(out["yaw"] == 0.0)


def test_estimator_rejects_bad_settings():
    timing = SensorTiming.of(SensorConfig(), 0.002)
    with pytest.raises(ValueError, match="update_every"):
        Estimator(SensorConfig(), timing, 2, update_every=0)
    with pytest.raises(ValueError, match="estimator_rate"):
        Navigator(SensorConfig(), TruthReader([0], [0], [0]), 0.002, estimator_rate=-1.0)


# ---------------------------------------------------------------------------------------------
# B environments in one suite and estimator: each is the single one with its seed
# ---------------------------------------------------------------------------------------------
def _moving_truth(env: int, t: int, n: int) -> TrueState:
    """A deterministic moving state of environment ``env``'s n quads at global tick t."""
    rng = np.random.default_rng([env, t])
    phase = 0.01 * t + env
    pos = np.stack([np.sin(phase + np.arange(n)), np.cos(phase) + np.arange(n), np.full(n, 1.5)], 1)
    quat = np.concatenate([np.ones((n, 1)), 0.05 * rng.normal(size=(n, 3))], axis=1)
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    vel = np.stack([np.cos(phase + np.arange(n)), -np.sin(phase) + 0 * np.arange(n), np.zeros(n)], 1)
    omega = 0.1 * rng.normal(size=(n, 3))
    sf = np.array([0.0, 0.0, 9.81]) + 0.2 * rng.normal(size=(n, 3))
    return TrueState(pos, quat, vel, omega, sf)


class _Pair:
    """A batched suite and estimator of B environments beside B single ones, driven alike."""

    def __init__(self, config: SensorConfig, n: int, seeds: list[int]) -> None:
        b = len(seeds)
        timing = SensorTiming.of(config, 0.002)
        self.n, self.b, self.t = n, b, 0
        self.suite = SensorSuite(config, n, seeds, num_envs=b)
        self.est = Estimator(config, timing, n * b, num_envs=b)
        self.singles = [(SensorSuite(config, n, s), Estimator(config, timing, n)) for s in seeds]
        self.reset(list(range(b)), seeds)

    def _truths(self, envs) -> list[TrueState]:
        return [_moving_truth(e, self.t, self.n) for e in envs]

    def _batched(self) -> TrueState:
        parts = self._truths(range(self.b))
        return TrueState(*(np.concatenate([getattr(p, f) for p in parts])
                           for f in ("pos", "quat", "vel", "omega", "specific_force")))

    def reset(self, envs: list[int], seeds: list[int]) -> None:
        truth = self._batched()
        mask = np.zeros(self.b, dtype=bool)
        mask[envs] = True
        rows = np.repeat(mask, self.n)
        full = len(envs) == self.b
        self.suite.reset(seeds, None if full else envs)
        self.est.reset(truth.pos[rows], truth.quat[rows], truth.vel[rows], None if full else envs)
        self.est.update(self.suite.sample(truth, None if full else mask))
        for e, s in zip(envs, seeds, strict=True):
            suite, est = self.singles[e]
            one = self._truths([e])[0]
            suite.reset(s)
            est.reset(one.pos, one.quat, one.vel)
            est.update(suite.sample(one))

    def step(self, ticks: int, paused: tuple[int, ...] = ()) -> None:
        mask = np.ones(self.b, dtype=bool)
        mask[list(paused)] = False
        for _ in range(ticks):
            self.t += 1
            truth = self._batched()
            self.est.update(self.suite.sample(truth, None if mask.all() else mask))
            for e, (suite, est) in enumerate(self.singles):
                if mask[e]:
                    est.update(suite.sample(self._truths([e])[0]))
            self.check()

    def check(self) -> None:
        """The estimates (at every tick; the sensors' bias and tick at the end of a phase,
        read less often so that a part of the schedule not written back would show)."""
        state = self.est.state.reshape(self.b, self.n, 13)
        for e, (_, est) in enumerate(self.singles):
            np.testing.assert_array_equal(state[e], est.state)

    def check_sensors(self) -> None:
        bias = self.suite.bias.reshape(self.b, self.n, 6)
        for e, (suite, _) in enumerate(self.singles):
            np.testing.assert_array_equal(bias[e], suite.bias)
            assert np.atleast_1d(self.suite.tick)[e] == suite.tick


@pytest.mark.slow
@pytest.mark.parametrize("preset", ["rtk", "degraded"])
def test_batched_estimator_is_each_single_one_on_one_schedule_and_after_it_parts(preset):
    """Three environments reset and stepped together (one schedule), then one restarted alone
    and one paused (their schedules part), then all reset together again: at every tick each
    environment's estimate, sensor bias and tick are exactly those of its single suite and
    estimator (RTK fixes, covariance steps and the noise blocks included)."""
    pair = _Pair(sensor_preset(preset), 2, [3, 4, 5])
    pair.check()
    assert pair.est._sync and pair.suite._sync
    pair.step(303)  # 6 RTK fusions, a noise block refill, 3 samples since the filter step
    pair.reset([1], [77])  # env 1 restarts alone: the schedules part
    assert not pair.est._sync and not pair.suite._sync
    pair.step(123)
    pair.check_sensors()
    pair.step(37, paused=(2,))
    pair.step(20)
    pair.check_sensors()
    pair.reset([0, 1, 2], [8, 9, 10])  # one schedule again
    assert pair.est._sync and pair.suite._sync
    pair.step(282)
    pair.step(1, paused=(0,))  # the schedules part in a step
    assert not pair.est._sync and not pair.suite._sync
    pair.step(140)
    pair.check_sensors()


def test_one_environment_parts_schedule_when_stepped_alone():
    """A single environment masked in a step (the only way B = 1 leaves its schedule) keeps
    the estimate of the unmasked run on the ticks it takes."""
    pair = _Pair(sensor_preset("rtk"), 3, [6])
    pair.step(62)
    pair.step(17, paused=(0,))
    assert not pair.est._sync and not pair.suite._sync
    pair.step(113)
    pair.check_sensors()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_a_broken_environment_leaves_the_others_fusing():
    """On one schedule, a non-finite state in one environment skips its fixes only: the
    other environment's estimate is that of its single estimator."""
    config = sensor_preset("rtk")
    timing = SensorTiming.of(config, 0.002)
    suite, est = SensorSuite(config, 2, [0, 1], num_envs=2), Estimator(config, timing, 4, num_envs=2)
    one_suite, one = SensorSuite(config, 2, 0), Estimator(config, timing, 2)
    start = (np.zeros((4, 3)), np.tile([1.0, 0, 0, 0], (4, 1)), np.zeros((4, 3)))
    est.reset(*start)
    one.reset(*(x[:2] for x in start))
    good, broken = _hover_truth(4), _hover_truth(2)
    good.pos[2:] = np.nan
    good.specific_force[2:] = np.inf
    for _ in range(120):  # two RTK fusions
        est.update(suite.sample(good))
        one.update(one_suite.sample(broken))
    assert est._sync
    np.testing.assert_array_equal(est.state[:2], one.state)
    assert not np.all(np.isfinite(est.state[2:]))


# ---------------------------------------------------------------------------------------------
# benchmark (no timing assertions: the figures are reported, not tested)
# ---------------------------------------------------------------------------------------------
def test_bench_mujoco_refuses_bad_arguments_in_one_line():
    """(Its figures: ``tests/app/test_cli.py``, ``mamtp bench mujoco --quick``.)"""
    with pytest.raises(ValueError, match="seconds"):
        bench_mujoco(seconds=0)
    with pytest.raises(ValueError, match="allowed"):
        bench_mujoco(seconds=0.01, preset="nope")


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_non_finite_truth_never_raises_and_shows_in_the_estimate():
    # a crashed simulation must not raise inside the estimator (docs/design.md §8: the env reports it)
    config = sensor_preset("rtk")
    timing = SensorTiming.of(config, 0.002)
    suite, est = SensorSuite(config, 2, 0), Estimator(config, timing, 2)
    est.reset(np.zeros((2, 3)), np.tile([1.0, 0, 0, 0], (2, 1)), np.zeros((2, 3)))
    broken = _hover_truth(2)
    broken.pos[1] = np.nan
    broken.specific_force[1] = np.inf
    for _ in range(120):  # two RTK fusions
        est.update(suite.sample(broken))
    assert not np.all(np.isfinite(est.state[1]))
