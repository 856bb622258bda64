"""The MJCF models load, step cleanly and have the physical properties docs/design.md §8 describes.

In the manner of mujoco_menagerie's tests: every model in models/ and a composed 3v3 and 9v9
scene are stepped 1 s under seeded random controls with no MuJoCo warning and finite state.
Oracles are MuJoCo's own computations (qfrc_actuator) or closed forms (m g / 4, 1 - 1/e).
"""

from __future__ import annotations

import math
from importlib import resources

import mujoco
import numpy as np
import pytest

from mamtp_mj.sim3d.scene import build_scene, model_path
from mamtp_mj.task import TaskConfig

MODEL_FILES = sorted(
    p.name for p in resources.files("mamtp.models").iterdir() if p.name.endswith(".xml")
)
WARNINGS = [w for name, w in mujoco.mjtWarning.__members__.items() if name != "mjNWARNING"]


def _load(name: str) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(str(model_path(name)))


def _quad() -> mujoco.MjModel:
    return _load("quadrotor.xml")


def _assert_clean(model: mujoco.MjModel, data: mujoco.MjData) -> None:
    for w in WARNINGS:
        assert data.warning[int(w)].number == 0, f"MuJoCo warning {w!r}"
    for field in ("qpos", "qvel", "act", "qacc", "sensordata"):
        assert np.all(np.isfinite(getattr(data, field))), f"non-finite {field}"


def _step_random(model: mujoco.MjModel, data: mujoco.MjData, seconds: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    lo, hi = model.actuator_ctrlrange[:, 0], model.actuator_ctrlrange[:, 1]
    for _ in range(round(seconds / model.opt.timestep)):
        data.ctrl[:] = rng.uniform(lo, hi)
        mujoco.mj_step(model, data)


def test_models_directory_holds_quadrotor_and_arena() -> None:
    assert {"quadrotor.xml", "arena.xml"} <= set(MODEL_FILES)


@pytest.mark.parametrize("name", MODEL_FILES)
def test_every_model_steps_1s_cleanly_under_random_controls(name: str) -> None:
    model = _load(name)
    data = mujoco.MjData(model)
    if model.nq >= 7:
        data.qpos[2] = 1.5  # lift the free body off the origin
    _step_random(model, data, 1.0, seed=0)
    _assert_clean(model, data)


@pytest.mark.slow
@pytest.mark.parametrize(("n", "m"), [(3, 3), (9, 9)])
def test_composed_scene_steps_1s_cleanly_under_random_controls(n: int, m: int) -> None:
    scene = build_scene(n, m)
    data = scene.make_data()
    rng = np.random.default_rng(1)
    ang = np.linspace(0.0, 2.0 * np.pi, n + m, endpoint=False)
    xy = 3.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)  # 3 m ring: > 0.2 m apart
    scene.place(data, xy[:n], rng.uniform(-np.pi, np.pi, n), xy[n:], 1.5)
    _step_random(scene.model, data, 1.0, seed=2)
    _assert_clean(scene.model, data)


def _mixer_from_gears(model: mujoco.MjModel) -> np.ndarray:
    """4x4 map thrusts -> (total thrust, roll, pitch, yaw torque) from site positions and gears."""
    body = model.site_bodyid[model.actuator_trnid[0, 0]]
    com = model.body_ipos[body]
    cols = []
    for a in range(model.nu):
        site = model.actuator_trnid[a, 0]
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.site_quat[site])
        rot = rot.reshape(3, 3)
        gear = model.actuator_gear[a]
        force, torque = rot @ gear[:3], rot @ gear[3:]
        moment = np.cross(model.site_pos[site] - com, force) + torque
        cols.append([force[2], *moment])
    return np.array(cols).T


def test_mixer_matches_mujoco_and_has_full_rank() -> None:
    model = _quad()
    mixer = _mixer_from_gears(model)
    assert np.linalg.matrix_rank(mixer) == 4
    assert np.linalg.cond(mixer) < 1e3
    data = mujoco.MjData(model)
    for a in range(model.nu):  # MuJoCo's own generalized force of a unit thrust on rotor a
        data.act[:] = 0.0
        data.act[a] = 1.0
        mujoco.mj_forward(model, data)
        qfrc = data.qfrc_actuator  # free joint at identity: [fx fy fz tx ty tz]
        np.testing.assert_allclose(qfrc[[2, 3, 4, 5]], mixer[:, a], atol=1e-12)
        np.testing.assert_allclose(qfrc[[0, 1]], 0.0, atol=1e-12)


def test_x_configuration_and_spin_directions() -> None:
    model = _quad()
    pos = np.array([model.site(f"rotor{k}").pos for k in range(4)])
    quadrants = np.sign(pos[:, :2])
    np.testing.assert_array_equal(quadrants, [[1, -1], [1, 1], [-1, 1], [-1, -1]])
    radii = np.linalg.norm(pos[:, :2], axis=1)
    np.testing.assert_allclose(radii, radii[0])
    k_yaw = np.array([model.actuator(f"thrust{k}").gear[5] for k in range(4)])
    assert k_yaw[0] == k_yaw[2] and k_yaw[1] == k_yaw[3] and k_yaw[0] == -k_yaw[1]
    assert 0.01 <= abs(k_yaw[0]) <= 0.02  # N m per N


def test_collision_geometry_matches_task_body_diameter() -> None:
    model = _quad()
    collides = (model.geom_contype != 0) | (model.geom_conaffinity != 0)
    colliding = np.flatnonzero(collides)
    assert len(colliding) == 1
    assert model.geom_type[colliding[0]] == mujoco.mjtGeom.mjGEOM_SPHERE
    assert 2.0 * model.geom_size[colliding[0], 0] == pytest.approx(TaskConfig().body_diameter)


def test_thrust_to_weight_at_least_two() -> None:
    model = _quad()
    weight = model.body_subtreemass[0] * np.linalg.norm(model.opt.gravity)
    max_thrust = model.actuator_ctrlrange[:, 1].sum()
    assert max_thrust / weight >= 2.0
    np.testing.assert_array_equal(model.actuator_ctrlrange, model.actuator_actrange)
    assert np.all(model.actuator_ctrlrange[:, 0] == 0.0)


@pytest.mark.parametrize("source", ["quadrotor", "scene"])
def test_hover_holds_altitude_within_1mm_for_1s(source: str) -> None:
    if source == "quadrotor":
        model = _quad()
        data = mujoco.MjData(model)
        data.qpos[2] = 1.5
        hover = model.body_subtreemass[0] * np.linalg.norm(model.opt.gravity) / 4.0
        data.ctrl[:] = data.act[:] = hover
        z_idx = [2]
    else:
        scene = build_scene(2, 2)
        model, data = scene.model, scene.make_data()
        scene.place(data, [[0, 0], [1, 0]], [0.3, -2.0], [[3, 0], [0, 3]], 1.5)
        z_idx = list(scene.qpos_idx[:, 2])
    z0 = data.qpos[z_idx].copy()
    for _ in range(round(1.0 / model.opt.timestep)):
        mujoco.mj_step(model, data)
    assert np.max(np.abs(data.qpos[z_idx] - z0)) < 1e-3
    _assert_clean(model, data)


def test_accelerometer_reads_plus_g_and_gyro_zero_in_hover() -> None:
    model = _quad()
    data = mujoco.MjData(model)
    data.ctrl[:] = data.act[:] = model.body_subtreemass[0] * 9.81 / 4.0
    for _ in range(10):
        mujoco.mj_step(model, data)
    gyro = data.sensor("imu_gyro").data
    accel = data.sensor("imu_accel").data
    np.testing.assert_allclose(gyro, 0.0, atol=1e-9)
    np.testing.assert_allclose(accel, [0.0, 0.0, np.linalg.norm(model.opt.gravity)], atol=1e-9)


def _step_response(model: mujoco.MjModel, steps: int) -> np.ndarray:
    data = mujoco.MjData(model)
    hi = model.actuator_ctrlrange[:, 1]
    data.ctrl[:] = hi
    out = []
    for _ in range(steps):
        mujoco.mj_step(model, data)
        out.append(data.act / hi)
    return np.array(out)


def test_motor_lag_is_the_euler_discretised_first_order_filter() -> None:
    model = _quad()
    assert np.all(model.actuator_dyntype == mujoco.mjtDyn.mjDYN_FILTER)
    tau = model.actuator_dynprm[:, 0]
    assert np.all((tau >= 0.01) & (tau <= 0.05))
    frac = _step_response(model, 20)
    k = np.arange(1, 21)[:, None]
    np.testing.assert_allclose(frac, 1.0 - (1.0 - model.opt.timestep / tau[None, :]) ** k)


def test_motor_lag_reaches_63_percent_at_tau() -> None:
    model = _quad()
    tau = float(model.actuator_dynprm[0, 0])
    model.opt.timestep = tau / 100.0  # fine step: the Euler filter approaches 1 - exp(-t / tau)
    frac = _step_response(model, 100)
    np.testing.assert_allclose(frac[-1], 1.0 - math.exp(-1.0), atol=0.003)
    assert np.all(frac[-10] < 1.0 - math.exp(-1.0))  # not reached at 0.9 tau
