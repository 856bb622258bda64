"""The CasADi quadrotor model and the tracking controller, off-line (no long flights)."""

from __future__ import annotations

import casadi as ca
import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.controllers.quad_model import (
    QuadParams,
    dynamics,
    dynamics_with_motors,
    hover_state,
    hover_thrusts,
)
from mamtp.controllers.tracking import (
    Gains,
    TrackingController,
    allocate,
    interpolate_heading,
    policy_setpoints,
)

from mamtp.bench.controller import compose_quads


@pytest.fixture(scope="module")
def model(quad_model) -> mujoco.MjModel:
    return quad_model


@pytest.fixture(scope="module")
def params(quad_params) -> QuadParams:
    return quad_params


@pytest.fixture(scope="module")
def ctrl(params) -> TrackingController:
    return TrackingController(params)


def test_params_read_from_the_compiled_model(model, params):
    assert params.mass == pytest.approx(float(model.body_subtreemass[1]))
    assert params.thrust_max == pytest.approx(float(model.actuator_ctrlrange[0, 1]))
    assert params.motor_tau == pytest.approx(float(model.actuator_dynprm[0, 0]))
    assert np.allclose(np.abs(params.rotor_moment[:, 2]), abs(model.actuator_gear[0, 5]))
    assert params.timestep == pytest.approx(model.opt.timestep)
    # X configuration: hover needs the same thrust on every rotor, a quarter of the weight
    assert np.allclose(hover_thrusts(params), params.weight / 4)


def test_prefixed_scene_gives_the_same_params(params):
    composed = QuadParams.from_mjmodel(compose_quads(2), prefix="q1/")
    for name in ("mass", "inertia", "rotor_pos", "rotor_axis", "rotor_moment", "motor_tau"):
        assert np.allclose(getattr(composed, name), getattr(params, name)), name


def test_params_from_the_task_scene(params):
    """The namespaced names of mamtp_mj.sim3d.scene (pursuer_0/quad, evader_0/thrust3, ...)."""
    scene = pytest.importorskip("mamtp_mj.sim3d.scene").build_scene(1, 1)
    for prefix in ("pursuer_0/", "evader_0/"):
        p = QuadParams.from_mjmodel(scene.model, prefix=prefix)
        assert p.mass == pytest.approx(params.mass)
        assert np.allclose(p.allocation_matrix(), params.allocation_matrix())


def test_missing_names_are_one_line_value_errors(model):
    with pytest.raises(ValueError, match="pursuer_0/quad"):
        QuadParams.from_mjmodel(model, prefix="pursuer_0/")


@settings(max_examples=25, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_symbolic_model_matches_mujoco(model, params, seed):
    """Oracle: MuJoCo's own forward dynamics for a random state and random rotor thrusts."""
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    q = rng.normal(size=4)
    data.qpos[:] = np.concatenate([rng.normal(size=3), q / np.linalg.norm(q)])
    data.qvel[:] = rng.normal(size=6) * 2
    thrust = rng.uniform(params.thrust_min, params.thrust_max, 4)
    data.act[:] = thrust
    data.ctrl[:] = thrust
    mujoco.mj_forward(model, data)
    x = np.concatenate([data.qpos, data.qvel])
    x_dot = np.array(dynamics(params)(x, thrust)).ravel()
    assert np.allclose(x_dot[7:13], data.qacc, atol=1e-8)
    assert np.allclose(x_dot[0:3], data.qvel[0:3])


def test_hover_is_an_equilibrium_of_the_controller(params, ctrl):
    thrust = ctrl.thrusts(hover_state((0.3, -0.2, 1.5), yaw=0.7)[None], np.zeros((1, 2)),
                          np.array([0.7]), np.zeros(1), 1.5)
    assert np.allclose(thrust, hover_thrusts(params), atol=1e-9)


def _closed_loop_eigenvalues(params: QuadParams, gains: Gains) -> np.ndarray:
    """Continuous-equivalent eigenvalues (ln(lambda) / dt) of the closed loop over one control
    period at hover: rigid body + motor lag (RK4, thrust command held), the controller and its
    motor-lag memory. Attitude as a small rotation vector (the quaternion has one redundant
    direction); the horizontal reference is held (a neutral integrator by design)."""
    ctrl = TrackingController(params, gains, compiled=False)
    law, dt = ctrl.function, ctrl.dt
    f = dynamics_with_motors(params)
    z = ca.SX.sym("z", 20)  # p 3, rotation vector 3, v 3, w 3, thrust 4, controller memory 4
    r = z[3:6]
    quat = ca.vertcat(ca.sqrt(1 - ca.sumsqr(r) / 4), r / 2)
    x = ca.vertcat(z[0:3], quat, z[6:12])
    cmd = ca.vertcat(0, 0, 0, 0, 1.5, 0, 0, 0, 0, 0, 0, z[16:20])
    u, mem = law(x, cmd)
    xm = ca.vertcat(x, z[12:16])
    k1 = f(xm, u)
    k2 = f(xm + dt / 2 * k1, u)
    k3 = f(xm + dt / 2 * k2, u)
    k4 = f(xm + dt * k3, u)
    nxt = xm + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    q = nxt[3:7] / ca.norm_2(nxt[3:7])
    z_next = ca.vertcat(nxt[0:3], 2 * q[1:4] * ca.sign(q[0]), nxt[7:17], mem[2:6])
    hover = hover_thrusts(params)
    z0 = np.concatenate([[0, 0, 1.5], np.zeros(9), hover, hover])
    jac = np.array(ca.Function("j", [z], [ca.jacobian(z_next, z)])(z0))
    return np.log(np.linalg.eigvals(jac).astype(complex)) / dt


def test_closed_loop_linearization_is_stable(params):
    """All 20 modes of the hover linearization (motor lag and the controller's own motor model
    included) decay, with margin and damping: the gains stabilize the CasADi model itself."""
    s = _closed_loop_eigenvalues(params, Gains())
    assert np.all(s.real < -0.5), np.sort(s.real)
    assert np.min(-s.real / np.abs(s)) > 0.35  # every mode damped (zeta > 0.35)


def test_unstable_gains_are_detected(params):
    """The eigenvalue check can fail: an attitude loop far too fast for the motor lag."""
    s = _closed_loop_eigenvalues(params, Gains(omega_att=150.0, zeta_att=0.2, motor_comp=0.0))
    assert np.any(s.real > 0)


def _alloc_fn(params):
    f = ca.SX.sym("f")
    tau = ca.SX.sym("tau", 3)
    return ca.Function("alloc", [f, tau], [allocate(params, f, tau)])


@pytest.mark.slow
@settings(max_examples=200, deadline=None)
@given(st.floats(-5, 20), st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(-0.2, 0.2))
def test_allocation_respects_limits_and_priority(params, f, tx, ty, tz):
    alloc = _alloc_fn(params)
    t = np.array(alloc(f, [tx, ty, tz])).ravel()
    assert np.all(t >= params.thrust_min - 1e-9) and np.all(t <= params.thrust_max + 1e-9)
    a = params.allocation_matrix()
    w = a @ t
    # the roll/pitch torque is kept whenever it fits at some collective thrust
    d_rp = np.linalg.solve(a, [0, tx, ty, 0])
    if np.ptp(d_rp) <= params.thrust_max - params.thrust_min - 1e-9:
        assert np.allclose(w[1:3], [tx, ty], atol=1e-9)
        # the yaw torque is never reversed and never exceeds the request
        assert -1e-9 <= w[3] * np.sign(tz) <= abs(tz) + 1e-9
    # feasible request: reproduced exactly
    exact = np.linalg.solve(a, [f, tx, ty, tz])
    if np.all(exact >= params.thrust_min) and np.all(exact <= params.thrust_max):
        assert np.allclose(t, exact, atol=1e-9)


def test_yaw_is_sacrificed_before_altitude(params):
    alloc = _alloc_fn(params)
    t = np.array(alloc(params.weight, [0.0, 0.0, 1.0])).ravel()  # absurd yaw request
    assert np.sum(t) == pytest.approx(params.weight)  # collective kept
    assert (params.allocation_matrix() @ t)[3] > 0  # yaw at what the rotors have left


def test_compiled_equals_virtual_machine_and_batch_equals_single(params, ctrl):
    rng = np.random.default_rng(3)
    n = 7
    state = np.tile(hover_state((0, 0, 1.5)), (n, 1))
    state[:, 0:3] += rng.normal(0, 0.1, (n, 3))
    state[:, 3:7] += rng.normal(0, 0.1, (n, 4))
    state[:, 7:13] = rng.normal(0, 1.0, (n, 6))
    vel, yaw, rate = rng.normal(size=(n, 2)), rng.uniform(-3, 3, n), rng.normal(size=n)
    vm = TrackingController(params, compiled=False)
    batched = ctrl.thrusts(state, vel, yaw, rate, 1.5).copy()
    assert np.allclose(batched, vm.thrusts(state, vel, yaw, rate, 1.5), atol=1e-10)
    single = TrackingController(params)
    for i in range(n):
        single.reset(state[i : i + 1])
        t = single.thrusts(state[i : i + 1], vel[i : i + 1], yaw[i : i + 1], rate[i : i + 1], 1.5)
        assert np.allclose(t[0], batched[i], atol=1e-10)
    assert np.all((batched >= params.thrust_min) & (batched <= params.thrust_max))


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**16), subset=st.lists(st.integers(0, 5), min_size=1, max_size=6,
                                                   unique=True))
def test_rows_compute_those_quads_bit_for_bit_and_leave_the_others(params, seed, subset):
    """A compiled controller's ``rows``: those quads' thrusts and memory are bit for bit those
    of a call over every quad (itself bit for bit CasADi's map), the others' are untouched."""
    rng = np.random.default_rng(seed)
    n = 6
    state = np.tile(hover_state((0, 0, 1.5)), (n, 1))
    state[:, 0:3] += rng.normal(0, 0.1, (n, 3))
    state[:, 7:13] = rng.normal(0, 1.0, (n, 6))
    vel, yaw, rate = rng.normal(size=(n, 2)), rng.uniform(-3, 3, n), rng.normal(size=n)
    full, part, mapped = (TrackingController(params) for _ in range(3))
    for c in (full, part, mapped):
        c.reset(state)
    mapped._rows_fn = None  # CasADi's own map over every quad
    want = full.thrusts(state, vel, yaw, rate, 1.5).copy()
    assert np.array_equal(mapped.thrusts(state, vel, yaw, rate, 1.5), want)
    assert np.array_equal(mapped.reference, full.reference)
    before_ref, before_motor = part.reference, part.motor_estimate
    got = part.thrusts(state, vel, yaw, rate, 1.5, rows=np.array(subset)).copy()
    others = np.setdiff1d(np.arange(n), subset)
    assert np.array_equal(got[subset], want[subset])
    assert np.array_equal(part.reference[subset], full.reference[subset])
    assert np.array_equal(part.motor_estimate[subset], full.motor_estimate[subset])
    assert np.array_equal(part.reference[others], before_ref[others])
    assert np.array_equal(part.motor_estimate[others], before_motor[others])


def test_reference_integrates_the_path_velocity(params):
    c = TrackingController(params)
    s = hover_state((1.0, 2.0, 1.5))[None]
    c.reset(s)
    for _ in range(10):
        c.thrusts(s, np.zeros((1, 2)), np.zeros(1), np.zeros(1), 1.5,
                  path_vel_xy=np.array([[1.0, -2.0]]))
    assert np.allclose(c.reference, [[1.0 + 10 * c.dt, 2.0 - 20 * c.dt]])
    # anti-windup: never further than max_ref_error from the quad
    for _ in range(1000):
        c.thrusts(s, np.zeros((1, 2)), np.zeros(1), np.zeros(1), 1.5,
                  path_vel_xy=np.array([[1.0, 0.0]]))
    assert np.linalg.norm(c.reference[0] - s[0, 0:2]) <= Gains().max_ref_error + 1e-2


def test_bad_inputs_are_value_errors(params, ctrl):
    with pytest.raises(ValueError, match="expected \\[N, 13\\]"):
        ctrl.thrusts(np.zeros((2, 12)), np.zeros((2, 2)), np.zeros(2), np.zeros(2), 1.5)
    with pytest.raises(ValueError, match="omega_att"):
        Gains(omega_att=-1.0)
    with pytest.raises(ValueError, match="speed_band"):
        Gains(speed_band=-0.01)
    with pytest.raises(ValueError, match="dt"):
        TrackingController(params, dt=0.0, compiled=False)


@settings(max_examples=100, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(-1, 1), st.floats(0, 1))
def test_policy_setpoints(h0, a, frac):
    dh = a * np.pi / 10
    h1 = (h0 + dh + np.pi) % (2 * np.pi) - np.pi
    v2d = 1.16 * np.array([[np.cos(h1), np.sin(h1)]])
    vel, yaw, rate = policy_setpoints(np.array([h0]), np.array([h1]), v2d, frac, 0.1)
    assert rate[0] == pytest.approx(dh / 0.1, abs=1e-9)
    assert yaw[0] == pytest.approx(h0 + frac * dh, abs=1e-9)
    assert np.linalg.norm(vel) == pytest.approx(1.16)  # speed kept
    # tracked velocity direction: the 2D direction turned by (frac - 1/2) of the step's turn
    ang = np.arctan2(vel[0, 1], vel[0, 0]) - (h1 + (frac - 0.5) * dh)
    assert abs((ang + np.pi) % (2 * np.pi) - np.pi) < 1e-9
    # its mean over the step is along the 2D velocity (no drift of the path)
    fr = np.linspace(0, 1, 201)
    mean = np.mean([policy_setpoints(np.array([h0]), np.array([h1]), v2d, f, 0.1)[0][0]
                    for f in fr], axis=0)
    cross = mean[0] * v2d[0, 1] - mean[1] * v2d[0, 0]
    assert abs(cross) < 1e-9
    y0, _ = interpolate_heading(np.array([h0]), np.array([h1]), 0.0, 0.1)
    assert y0[0] == pytest.approx(h0)


def test_motor_model_mirrors_mujoco_and_reset_masks(model, params):
    """The controller's copy of the rotor filter equals MuJoCo's act (same Euler step)."""
    c = TrackingController(params)
    data = mujoco.MjData(model)
    data.qpos[:] = hover_state((0, 0, 1.5))[:7]
    data.act[:] = [0.0, 0.5, 1.0, 2.0]
    c.reset(np.concatenate([data.qpos, data.qvel])[None], thrust=data.act[None].copy())
    rng = np.random.default_rng(1)
    for _ in range(200):
        x = np.concatenate([data.qpos, data.qvel])[None]
        data.ctrl[:] = c.thrusts(x, rng.normal(size=(1, 2)), rng.normal(size=1), np.zeros(1), 1.5)[0]
        mujoco.mj_step(model, data)
        assert np.allclose(c.motor_estimate[0], data.act, atol=1e-9)
    two = np.tile(hover_state((1, 2, 1.5)), (2, 1))
    c.reset(two)
    two[:, 0] += 5.0
    c.reset(two, mask=np.array([False, True]), thrust=np.ones((2, 4)))
    assert np.allclose(c.reference, [[1, 2], [6, 2]])
    assert np.allclose(c.motor_estimate, [hover_thrusts(params), np.ones(4)])
