"""``mamtp bench controller``: the low-level controller flown in MuJoCo (tracking figures) and
its cost per quad per call. The same flights are the tests of tests/sim3d/test_controller_flight.py.

The command chain is the 2D model's (docs/design.md §3 and §8): policy action -> ``step_heading`` ->
``pursuer_velocity`` (the very functions of :mod:`mamtp_mj.rules.motion`) -> velocity set-point held
for the policy step, yaw set-point turning at a constant rate from the old heading to the new
one (:func:`mamtp.controllers.tracking.interpolate_heading`), altitude ``task.altitude`` ->
:class:`mamtp.controllers.tracking.TrackingController` at every physics step (500 Hz) -> thrusts.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from dm_control import mjcf

from mamtp.controllers.quad_model import QuadParams, hover_thrusts
from mamtp.controllers.tracking import CMD_DIM, Gains, TrackingController, policy_setpoints
from mamtp_mj.rules.motion import pursuer_velocity, step_heading, wrap_angle
from mamtp_mj.sim3d.estimator import Navigator
from mamtp_mj.sim3d.scene import model_path
from mamtp_mj.sim3d.sensors import TruthReader, quat_mul, sensor_preset
from mamtp_mj.task import TaskConfig


def compose_quads(n: int) -> mujoco.MjModel:
    """n copies of models/quadrotor.xml (names ``q{i}/...``) 2 m apart, contacts disabled.

    Composed with dm_control's ``mjcf``, as the task's scene is (:func:`build_scene`)."""
    if not (isinstance(n, int) and n >= 1):
        raise ValueError(f"n={n!r} quads: must be an int >= 1")
    root = mjcf.RootElement(model=f"fleet_{n}")
    for i in range(n):
        quad = mjcf.from_path(str(model_path("quadrotor.xml")))
        quad.model = f"q{i}"
        quad.find("joint", "root").remove()
        frame = root.attach(quad)
        frame.pos = [2.0 * i, 0.0, 0.0]
        frame.add("freejoint", name="root")
        root.option.timestep = quad.option.timestep
    model = mujoco.MjModel.from_xml_string(root.to_xml_string(), assets=root.get_assets())
    model.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    return model


class QuadFleet:
    """N quads in one MjData, each with the tracking controller (one batched call per step)
    and the sensors and estimator of :mod:`mamtp_mj.sim3d.estimator` (preset ``sensors``)."""

    def __init__(self, n: int, sensors: str = "ideal", seed: int = 0, gains: Gains | None = None,
                 model: mujoco.MjModel | None = None):
        self.n = n
        self.model = model if model is not None else compose_quads(n)
        self.data = mujoco.MjData(self.model)
        self.params = QuadParams.from_mjmodel(self.model, prefix="q0/")
        self.controller = TrackingController(self.params, gains)
        m = self.model
        jnt = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, f"q{i}/root") for i in range(n)]
        body = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"q{i}/quad") for i in range(n)]
        sens = [[m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"q{i}/{s}")]
                 for i in range(n)] for s in ("imu_gyro", "imu_accel")]
        self.qpos_idx = (m.jnt_qposadr[jnt][:, None] + np.arange(7)).ravel()
        self.qvel_idx = (m.jnt_dofadr[jnt][:, None] + np.arange(6)).ravel()
        reader = TruthReader(m.jnt_qposadr[jnt], m.jnt_dofadr[jnt], body, sens[0], sens[1],
                             gravity=m.opt.gravity)
        self.navigator = Navigator(sensor_preset(sensors), reader, m.opt.timestep, seed=seed)
        self.seed = seed
        self._state = np.zeros((n, 13))

    @property
    def timestep(self) -> float:
        """Physics (and control) period, s."""
        return float(self.model.opt.timestep)

    def set_state(self, state: np.ndarray, thrust: np.ndarray | None = None) -> None:
        """Place every quad at ``state`` [N, 13]; motor thrusts ``thrust`` [N, 4] (default hover)."""
        d = self.data
        mujoco.mj_resetData(self.model, d)
        d.qpos[self.qpos_idx] = state[:, 0:7].ravel()
        d.qvel[self.qvel_idx] = state[:, 7:13].ravel()
        act = (np.tile(hover_thrusts(self.params), (self.n, 1)) if thrust is None
               else np.asarray(thrust, float).reshape(self.n, 4))
        d.act[:] = act.ravel()
        mujoco.mj_forward(self.model, d)
        self.navigator.reset(d, seed=self.seed)
        self.controller.reset(self.estimate(), thrust=act)

    def truth(self) -> np.ndarray:
        """True state [N, 13] (pos, quat wxyz, vel world, ang. vel body)."""
        self._state[:, 0:7] = self.data.qpos[self.qpos_idx].reshape(self.n, 7)
        self._state[:, 7:13] = self.data.qvel[self.qvel_idx].reshape(self.n, 6)
        return self._state

    def estimate(self) -> np.ndarray:
        """Estimated state [N, 13], what the controller sees."""
        return self.navigator.state

    def step(self, vel_xy_sp, yaw_sp, yaw_rate_ff, alt_sp, path_vel_xy=None) -> None:
        """One control call on the estimate, then one physics step and one sensor step."""
        thrust = self.controller.thrusts(self.estimate(), vel_xy_sp, yaw_sp, yaw_rate_ff, alt_sp,
                                         path_vel_xy=path_vel_xy)
        self.data.ctrl[:] = thrust.ravel()
        mujoco.mj_step(self.model, self.data)
        self.navigator.step(self.data)


def flying_state(pos_xy: np.ndarray, heading: np.ndarray, speed: float | np.ndarray,
                 altitude: float) -> np.ndarray:
    """States [N, 13]: level, yaw = heading, velocity ``speed`` along the heading, at altitude."""
    n = len(heading)
    s = np.zeros((n, 13))
    s[:, 0:2] = pos_xy
    s[:, 2] = altitude
    s[:, 3] = np.cos(heading / 2)
    s[:, 6] = np.sin(heading / 2)
    s[:, 7] = speed * np.cos(heading)
    s[:, 8] = speed * np.sin(heading)
    return s


@dataclass
class Flight:
    """Record of a flight: per physics step (index s) and per policy step (index k), SI units."""

    time: np.ndarray  # [S] s
    pos: np.ndarray  # [S, N, 3] true position
    yaw: np.ndarray  # [S, N] true yaw, rad
    yaw_sp: np.ndarray  # [S, N] yaw set-point, rad
    speed: np.ndarray  # [S, N] true horizontal speed, m/s
    tilt: np.ndarray  # [S, N] angle of body z from world z, rad
    pos_policy: np.ndarray  # [K+1, N, 3] true position at the policy steps
    path_2d: np.ndarray  # [K+1, N, 2] the 2D model's path driven by the same actions
    course: np.ndarray | None = None  # [S, N] true direction of the horizontal velocity, rad
    course_sp: np.ndarray | None = None  # [S, N] direction of the velocity set-point, rad


def fly_policy(fleet: QuadFleet, actions: np.ndarray, task: TaskConfig, speed: float | None = None,
               heading0: np.ndarray | None = None, state0: np.ndarray | None = None,
               record: bool = True) -> Flight:
    """Fly ``actions`` [K, N] (policy actions in [-1, 1], one per policy step) through the
    command chain at ``speed`` (default ``task.pursuer_speed``); the 2D model's path is
    integrated beside it from the same start. Start: ``state0`` or level flight at speed."""
    k_steps, n = actions.shape
    speed = task.pursuer_speed if speed is None else float(speed)
    chain = task.replace(apf=False, pursuer_speed=speed)
    h = np.zeros(n) if heading0 is None else np.asarray(heading0, float).copy()
    if state0 is None:
        state0 = flying_state(np.zeros((n, 2)), h, speed, task.altitude)
    fleet.set_state(state0)
    sub = round(task.dt / fleet.timestep)
    s_total = k_steps * sub
    pos = np.zeros((s_total, n, 3)) if record else np.zeros((0, n, 3))
    yaw = np.zeros((s_total, n)) if record else np.zeros((0, n))
    yaw_sp_log, spd, tilt = np.zeros_like(yaw), np.zeros_like(yaw), np.zeros_like(yaw)
    course, course_sp = np.zeros_like(yaw), np.zeros_like(yaw)
    p2d = np.zeros((k_steps + 1, n, 2))
    p2d[0] = state0[:, 0:2]
    pos_k = np.zeros((k_steps + 1, n, 3))
    pos_k[0] = state0[:, 0:3]
    alt = np.full(n, task.altitude)
    dummy_target = np.zeros((n, 2))
    for k in range(k_steps):
        h_new = step_heading(h, actions[k], chain)
        est_xy = fleet.estimate()[:, 0:2]
        vel = pursuer_velocity(est_xy, h_new, dummy_target, chain)
        p2d[k + 1] = p2d[k] + vel * task.dt
        for j in range(sub):
            v_sp, yaw_sp, rate = policy_setpoints(h, h_new, vel, j / sub, task.dt)
            fleet.step(v_sp, yaw_sp, rate, alt, path_vel_xy=vel)
            if record:
                s = k * sub + j
                x = fleet.truth()
                pos[s] = x[:, 0:3]
                q = x[:, 3:7]
                yaw[s] = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]),
                                    1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
                yaw_sp_log[s] = yaw_sp + rate * fleet.timestep  # set-point at the step's end
                spd[s] = np.hypot(x[:, 7], x[:, 8])
                course[s] = np.arctan2(x[:, 8], x[:, 7])
                course_sp[s] = np.arctan2(v_sp[:, 1], v_sp[:, 0])
                tilt[s] = np.arccos(np.clip(1 - 2 * (q[:, 1] ** 2 + q[:, 2] ** 2), -1, 1))
        h = h_new
        pos_k[k + 1] = fleet.truth()[:, 0:3]
    t = (np.arange(s_total) + 1) * fleet.timestep
    return Flight(t, pos, yaw, yaw_sp_log, spd, tilt, pos_k, p2d, course, course_sp)


def wrap(a: np.ndarray) -> np.ndarray:
    """Angles wrapped to (-pi, pi] (the task's convention, ``motion.wrap_angle``)."""
    return wrap_angle(np.asarray(a, dtype=np.float64))


def turn_figures(f: Flight, speed: float, altitude: float, skip: float = 0.3) -> dict[str, float]:
    """Yaw error RMS (deg, against the yaw set-point), largest altitude error (m), largest and
    RMS speed error (fractions of ``speed``), RMS course error (deg, direction of the velocity
    against that of its set-point); all after ``skip`` s but the altitude (all along)."""
    keep = f.time > skip + 1e-9
    err = wrap(f.yaw[keep] - f.yaw_sp[keep])
    out = {
        "heading_rms_deg": float(np.degrees(np.sqrt(np.mean(err**2)))),
        "altitude_err_m": float(np.max(np.abs(f.pos[:, :, 2] - altitude))),
        "speed_err_frac": float(np.max(np.abs(f.speed[keep] - speed)) / speed),
        "speed_rms_frac": float(np.sqrt(np.mean((f.speed[keep] - speed) ** 2)) / speed),
    }
    if f.course is not None and f.course_sp is not None:
        c_err = wrap(f.course[keep] - f.course_sp[keep])
        out["course_rms_deg"] = float(np.degrees(np.sqrt(np.mean(c_err**2))))
    return out


def heading_step_actions(task: TaskConfig, angle: float = np.pi / 2, hold: float = 2.0) -> np.ndarray:
    """Actions [K, 1] that turn the heading by ``angle`` rad at the full rate, then hold."""
    steps = angle / task.max_turn_per_step
    full = int(np.floor(steps + 1e-9))
    a = [1.0] * full + ([steps - full] if steps - full > 1e-9 else [])
    a += [0.0] * round(hold / task.dt)
    return np.array(a)[:, None]


def random_actions(seed: int, k_steps: int, n: int = 1) -> np.ndarray:
    """Uniform random actions [K, N] in [-1, 1] (the policy's action range), seeded."""
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (k_steps, n))


def hover_figures(sensors: str, duration: float = 5.0, settle: float = 1.0, seed: int = 0,
                  task: TaskConfig | None = None) -> dict[str, float]:
    """Hold a point from a disturbed start (motors at rest, 3 deg tilt): largest horizontal and
    vertical distance (m) from the set-point after ``settle`` s."""
    task = task or TaskConfig()
    fleet = QuadFleet(1, sensors, seed)
    x0 = flying_state(np.zeros((1, 2)), np.array([0.3]), 0.0, task.altitude)
    tilt = np.radians(3.0)
    x0[0, 3:7] = [np.cos(tilt / 2) * np.cos(0.15), np.sin(tilt / 2), 0.0, np.cos(tilt / 2) * np.sin(0.15)]
    x0[0, 3:7] /= np.linalg.norm(x0[0, 3:7])
    fleet.set_state(x0, thrust=np.zeros((1, 4)))
    steps = round(duration / fleet.timestep)
    target = x0[0, 0:3]
    xy, z = [], []
    zero = np.zeros((1, 2))
    for s in range(steps):
        fleet.step(zero, np.array([0.3]), np.zeros(1), task.altitude)
        if (s + 1) * fleet.timestep > settle:
            p = fleet.truth()[0, 0:3]
            xy.append(np.hypot(*(p[0:2] - target[0:2])))
            z.append(abs(p[2] - target[2]))
    return {"hover_xy_err_m": float(np.max(xy)), "hover_z_err_m": float(np.max(z))}


def parity_rms(seed: int = 0, duration: float = 60.0, sensors: str = "rtk",
               task: TaskConfig | None = None) -> float:
    """RMS (m) over the policy steps of the distance between the quad's true horizontal path and
    the 2D model's path under the same random actions (a new one every ``task.dt``)."""
    task = task or TaskConfig()
    fleet = QuadFleet(1, sensors, seed)
    actions = random_actions(seed, round(duration / task.dt))
    f = fly_policy(fleet, actions, task, record=False)
    d = np.linalg.norm(f.pos_policy[:, :, 0:2] - f.path_2d, axis=-1)
    return float(np.sqrt(np.mean(d**2)))


def divergence_trials(n_trials: int = 1000, duration: float = 2.0, batch: int = 100,
                      sensors: str = "ideal", task: TaskConfig | None = None) -> dict[str, Any]:
    """``n_trials`` randomized flights, trial i seeded with i: initial tilt up to 20 deg about a
    random horizontal axis, random yaw, body rates up to 2 rad/s, velocity up to the evaders'
    top speed, motors at hover; commands: random actions every policy step at a random speed
    in [0, 1.2 v_p]. Returns counts of non-finite states and flips, the largest tilt (deg) and
    the largest final altitude error (m)."""
    task = task or TaskConfig()
    if n_trials % batch:
        raise ValueError(f"n_trials={n_trials} must be a multiple of batch={batch}")
    model = compose_quads(batch)
    nan = flips = 0
    max_tilt = final_alt = 0.0
    for b0 in range(0, n_trials, batch):
        x0 = np.zeros((batch, 13))
        acts, speeds = [], np.zeros(batch)
        for i in range(batch):
            rng = np.random.default_rng(b0 + i)
            axis_angle = rng.uniform(-np.pi, np.pi)
            tilt = np.radians(20.0) * rng.uniform(0, 1)
            yaw = rng.uniform(-np.pi, np.pi)
            q_yaw = np.array([np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
            q_tilt = np.array([np.cos(tilt / 2), np.sin(tilt / 2) * np.cos(axis_angle),
                               np.sin(tilt / 2) * np.sin(axis_angle), 0.0])
            x0[i, 0:3] = [0.0, 0.0, task.altitude]
            x0[i, 3:7] = quat_mul(np.asarray(q_tilt)[None], np.asarray(q_yaw)[None])[0]
            v_dir = rng.uniform(-np.pi, np.pi)
            x0[i, 7:9] = rng.uniform(0, 1.2 * task.pursuer_speed) * np.array([np.cos(v_dir), np.sin(v_dir)])
            x0[i, 10:13] = rng.uniform(-2.0, 2.0, 3)
            speeds[i] = rng.uniform(0, 1.2 * task.pursuer_speed)
            acts.append(rng.uniform(-1, 1, round(duration / task.dt)))
        fleet = QuadFleet(batch, sensors, seed=b0, model=model)
        actions = np.array(acts).T
        heading0 = np.arctan2(2 * (x0[:, 3] * x0[:, 6] + x0[:, 4] * x0[:, 5]),
                              1 - 2 * (x0[:, 5] ** 2 + x0[:, 6] ** 2))
        f = fly_policy_speeds(fleet, actions, task, speeds, heading0, x0)
        finite = np.all(np.isfinite(f.pos), axis=(0, 2)) & np.all(np.isfinite(f.tilt), axis=0)
        nan += int(np.sum(~finite))
        flips += int(np.sum(np.nanmax(f.tilt, axis=0) >= np.pi / 2))
        max_tilt = max(max_tilt, float(np.degrees(np.nanmax(f.tilt))))
        final_alt = max(final_alt, float(np.nanmax(np.abs(f.pos[-1, :, 2] - task.altitude))))
    return {"trials": n_trials, "non_finite": nan, "flips": flips, "max_tilt_deg": max_tilt,
            "final_alt_err_m": final_alt}


def fly_policy_speeds(fleet: QuadFleet, actions: np.ndarray, task: TaskConfig, speeds: np.ndarray,
                      heading0: np.ndarray, state0: np.ndarray) -> Flight:
    """:func:`fly_policy` with a different speed per quad (velocity scaled after the chain)."""
    k_steps, n = actions.shape
    fleet.set_state(state0)
    sub = round(task.dt / fleet.timestep)
    pos = np.zeros((k_steps * sub, n, 3))
    tilt = np.zeros((k_steps * sub, n))
    h = heading0.copy()
    alt = np.full(n, task.altitude)
    chain = task.replace(apf=False)
    for k in range(k_steps):
        h_new = step_heading(h, actions[k], chain)
        vel = pursuer_velocity(fleet.estimate()[:, 0:2], h_new, np.zeros((n, 2)), chain)
        vel = vel * (speeds / task.pursuer_speed)[:, None]
        for j in range(sub):
            v_sp, yaw_sp, rate = policy_setpoints(h, h_new, vel, j / sub, task.dt)
            fleet.step(v_sp, yaw_sp, rate, alt, path_vel_xy=vel)
            x = fleet.truth()
            pos[k * sub + j] = x[:, 0:3]
            tilt[k * sub + j] = np.arccos(np.clip(1 - 2 * (x[:, 4] ** 2 + x[:, 5] ** 2), -1, 1))
        h = h_new
    empty = np.zeros((0, n))
    return Flight(np.arange(1, k_steps * sub + 1) * fleet.timestep, pos, empty, empty, empty,
                  tilt, np.zeros((0, n, 3)), np.zeros((0, n, 2)))


def controller_timing(n: int, repeats: int = 2000, seed: int = 0) -> dict[str, float]:
    """Microseconds per quad per call for ``n`` quads: the ``thrusts`` method, the packed call,
    and the baseline, a plain Python call of the (uncompiled) CasADi Function, quad by quad."""
    model = compose_quads(1)
    params = QuadParams.from_mjmodel(model, prefix="q0/")
    ctrl = TrackingController(params)
    rng = np.random.default_rng(seed)
    state = flying_state(rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, n), 1.0, 1.5)
    vel, yaw, rate = rng.uniform(-1, 1, (n, 2)), rng.uniform(-3, 3, n), rng.uniform(-3, 3, n)
    alt = np.full(n, 1.5)
    ctrl.thrusts(state, vel, yaw, rate, alt)

    def per_quad(fn, reps: int) -> float:
        best = np.inf
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(reps):
                fn()
            best = min(best, (time.perf_counter() - t0) / reps)
        return best / n * 1e6

    cmd = np.zeros((n, CMD_DIM))
    cmd[:, 0:2], cmd[:, 2], cmd[:, 3], cmd[:, 4] = vel, yaw, rate, alt
    cmd[:, 11:15] = hover_thrusts(params)
    out = {
        "thrusts_us_per_quad": per_quad(lambda: ctrl.thrusts(state, vel, yaw, rate, alt), repeats),
        "packed_us_per_quad": per_quad(lambda: ctrl.thrusts_packed(state, cmd), repeats),
    }
    fun = ctrl.function

    def plain() -> None:
        for i in range(n):
            fun(state[i], cmd[i])

    out["plain_casadi_us_per_quad"] = per_quad(plain, max(1, repeats // (10 * n)))
    out["speedup_vs_plain"] = out["plain_casadi_us_per_quad"] / out["thrusts_us_per_quad"]
    return out


def bench_controller(quick: bool = False) -> dict[str, Any]:
    """Controller cost (batched over 64 quads and single) and the MuJoCo tracking figures."""
    task = TaskConfig()
    out: dict[str, Any] = {"cpu_count": os.cpu_count(), "control_rate_hz": 500.0}
    reps = 300 if quick else 3000
    batched, single = controller_timing(64, reps), controller_timing(1, reps)
    out["controller_us_per_quad"] = round(batched["thrusts_us_per_quad"], 3)
    out["controller_us_per_quad_single"] = round(single["thrusts_us_per_quad"], 3)
    out["controller_packed_us_per_quad"] = round(batched["packed_us_per_quad"], 3)
    out["controller_packed_us_single"] = round(single["packed_us_per_quad"], 3)
    out["plain_casadi_call_us_per_quad"] = round(batched["plain_casadi_us_per_quad"], 3)
    out["controller_speedup_vs_plain_call"] = round(batched["speedup_vs_plain"], 1)
    for name, sensors in (("ideal", "ideal"), ("rtk", "rtk")):
        for key, value in hover_figures(sensors).items():
            out[f"{key}_{name}"] = round(value, 4)
    for label, rel in (("pursuer", 1.0), ("evader", 1.2)):
        speed = task.pursuer_speed * rel
        for shape, actions in (("step90", heading_step_actions(task)),
                               ("turn", np.ones((30, 1)))):
            f = fly_policy(QuadFleet(1, "ideal"), actions, task, speed=speed)
            for key, value in turn_figures(f, speed, task.altitude).items():
                out[f"{shape}_{label}_{key}"] = round(value, 4)
    out["parity_duration_s"] = 10.0 if quick else 60.0
    out["parity_rms_m_rtk"] = round(parity_rms(0, out["parity_duration_s"]), 4)
    # the same through Pursuit3D (scene, sensors, estimator, border), APF off and on
    from mamtp_mj.evaluation.parity import random_command_parity

    for apf in (False, True):
        tag = "apf" if apf else "no_apf"
        for seed in (1, 2, 3) if not quick else (1,):
            r = random_command_parity(seed=seed, seconds=out["parity_duration_s"], apf=apf)
            out[f"pursuit3d_parity_rms_m_{tag}_seed{seed}"] = round(r["parity_rms_m"], 4)
            out[f"pursuit3d_max_radius_m_{tag}_seed{seed}"] = round(r["max_radius_m"], 3)
    trials = divergence_trials(100 if quick else 1000, sensors="rtk")
    out.update({f"divergence_{k}": (round(v, 3) if isinstance(v, float) else v)
                for k, v in trials.items()})
    return out
