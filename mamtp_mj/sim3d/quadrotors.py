"""The MuJoCo quadrotors as a dynamics of the task's episode (docs/design.md §1 and §8).

One policy step (``task.dt``): every pursuer's heading is integrated from its action and its 2D
velocity computed with the APF (the very functions of :mod:`mamtp_mj.rules.motion`), from the
*estimated* positions; every evader's velocity comes from its path policy. Inside the step, at
the controller's rate, the CasADi-derived controller turns set-points and the estimated state
into rotor thrusts; the sensors (RTK GNSS + IMU) and the estimator run at their own rates.
The episode judges captures and collisions on the *true* state this returns, plus the MuJoCo
contacts between two pursuers; a quad that flips, loses altitude or goes non-finite is a crash.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np
from mamtp.controllers.quad_model import QuadParams
from mamtp.controllers.tracking import TrackingController

from mamtp_mj.episode import XY, Frame, Motion
from mamtp_mj.rules.evaders import evader_step
from mamtp_mj.rules.events import gather_targets
from mamtp_mj.rules.motion import clamp_to_arena, pursuer_velocity, step_heading
from mamtp_mj.sim3d.commands import CommandChain
from mamtp_mj.sim3d.estimator import Navigator
from mamtp_mj.sim3d.safety import DEFAULT as DEFAULT_SAFETY
from mamtp_mj.sim3d.safety import check_name, make_filter
from mamtp_mj.sim3d.scene import Scene, build_scene
from mamtp_mj.sim3d.sensors import PRESETS, ArenaViews, TruthReader, sensor_preset
from mamtp_mj.sim3d.stepping import arena_stepper
from mamtp_mj.sim3d.tick_compiled import compiled_tick_inputs
from mamtp_mj.task import TaskConfig

_BADQPOS = int(mujoco.mjtWarning.mjWARN_BADQPOS)
_BADQVEL = int(mujoco.mjtWarning.mjWARN_BADQVEL)
_BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


@dataclass(frozen=True)
class SimConfig:
    """MuJoCo-side settings (s, Hz, m, deg). Defaults: docs/mujoco.md and docs/controller.md."""

    physics_timestep: float = 0.002  # s: 500 Hz physics
    control_every: int = 1  # physics steps per controller call: 500 Hz control
    estimator_rate: float = 100.0  # Hz: EKF steps (IMU-propagated between them, fresh at 500 Hz)
    border_brake: float = 4.0  # m/s^2: deceleration planned toward the arena border
    border_lag: float = 0.2  # s: how late a quad answers a braking set-point (attitude, motors)
    turn_ff_tau: float = 0.25  # s: low-pass of the turn rate whose centripetal feed-forward is used
    evader_ff_tau: float = 0.0  # s: the same for the evaders' turn (of their path velocity)
    apf_lead: float = 0.1  # s: pursuers repel each other from their positions predicted this far
    crash_tilt_deg: float = 75.0  # a body z-axis tilted more than this is a flip
    crash_altitude_error: float = 1.0  # m from the flight altitude: loss of altitude
    safety: str = DEFAULT_SAFETY  # pursuer-pursuer safety filter (mamtp_mj.sim3d.safety)

    def __post_init__(self) -> None:
        if not (self.physics_timestep > 0 and math.isfinite(self.physics_timestep)):
            raise ValueError(f"physics_timestep={self.physics_timestep!r}: must be a positive number of s")
        if not (isinstance(self.control_every, int) and self.control_every >= 1):
            raise ValueError(f"control_every={self.control_every!r}: must be an integer >= 1")
        if not 0 < self.crash_tilt_deg < 180:
            raise ValueError(f"crash_tilt_deg={self.crash_tilt_deg!r}: must be in (0, 180)")
        if not self.border_brake > 0:
            raise ValueError(f"border_brake={self.border_brake!r}: must be > 0 m/s^2")
        if not self.border_lag >= 0:
            raise ValueError(f"border_lag={self.border_lag!r}: must be >= 0 s")
        for name in ("turn_ff_tau", "evader_ff_tau", "apf_lead"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name}={getattr(self, name)!r}: must be >= 0 s")
        if not self.crash_altitude_error > 0:
            raise ValueError(f"crash_altitude_error={self.crash_altitude_error!r}: must be > 0 m")
        check_name(self.safety)


class Quadrotors:
    """B arenas of N = n + m quads (a :class:`~mamtp_mj.episode.Dynamics`): B ``MjData`` of one
    compiled model (no interaction between them) stepped one after the other with ``mj_step``;
    controller, sensors, estimator and command chain run once per call over all B x N quads.
    The pursuers perceive the estimate. ``on_frame`` (called after every physics step, for
    rendering) and the greying of captured evaders need B = 1. ``visual``: the model keeps the
    geoms that only show (default: only with ``on_frame``); without them the physics is the
    same bit for bit, and faster (``build_scene``)."""

    def __init__(self, task: TaskConfig, num_envs: int = 1, sensors: str = "rtk",
                 sim: SimConfig | None = None, on_frame: Callable[[], None] | None = None,
                 threads: int = 1, visual: bool | None = None) -> None:
        if sensors not in PRESETS:
            raise ValueError(f"sensors={sensors!r} is not allowed: one of {', '.join(PRESETS)}")
        if not (isinstance(num_envs, (int, np.integer)) and num_envs >= 1):
            raise ValueError(f"num_envs={num_envs!r} is not allowed: must be an int >= 1")
        self.task, self.n, self.num_envs = task, task.n_pursuers, int(num_envs)
        if on_frame is not None and self.num_envs > 1:
            raise ValueError(f"frame_hook needs num_envs=1 (got {num_envs}): it renders one arena")
        if not (isinstance(threads, (int, np.integer)) and threads >= 1):
            raise ValueError(f"threads={threads!r} is not allowed: must be an int >= 1")
        # mj_step releases the GIL: the arenas' physics steps run on this many threads
        self.threads = min(int(threads), self.num_envs)
        self._pool = ThreadPoolExecutor(self.threads - 1) if self.threads > 1 else None
        self.sim = sim or SimConfig()
        self.sensors = sensors
        self.on_frame = on_frame
        self.scene: Scene = build_scene(task.n_pursuers, task.n_evaders,
                                        physics_timestep=self.sim.physics_timestep,
                                        arena_radius=task.arena_radius,
                                        visual=on_frame is not None if visual is None else visual)
        self.model = self.scene.model
        self.datas = [self.scene.make_data() for _ in range(self.num_envs)]
        self.data = self.datas[0]
        self.physics_per_step = self._physics_per_step()
        self._build_chain()
        self._owner = self._geom_owner()
        self._make_evaders_intangible()
        self._cos_tilt = math.cos(math.radians(self.sim.crash_tilt_deg))
        self.alt_err = np.zeros(self.num_envs)  # m, per environment: of the last step
        self.track_err = np.zeros(self.num_envs)  # m
        # per environment: the policy steps of its episode at which the safety layer changed
        # some pursuer's command (0 where no pair came close: the episode is the one without)
        self.safety_steps = np.zeros(self.num_envs, dtype=np.int64)
        self._started = False  # the estimator has started (a first reset)
        self._greyed = np.zeros((self.num_envs, task.n_evaders), dtype=bool)

    # ---- construction ----
    def _physics_per_step(self) -> int:
        steps = self.task.dt / self.sim.physics_timestep
        if abs(steps - round(steps)) > 1e-6:
            raise ValueError(f"dt={self.task.dt} s is not a whole number of physics steps of "
                             f"{self.sim.physics_timestep} s")
        return int(round(steps))

    def _build_chain(self) -> None:
        """Controller, sensors + estimator, command chain, and the arrays they write."""
        sim, nb = self.sim, self.num_envs
        params = QuadParams.from_mjmodel(self.model, prefix=f"{self.scene.quad_names[0]}/")
        self.controller = TrackingController(params, dt=sim.physics_timestep * sim.control_every)
        reader = TruthReader.from_scene(self.scene)
        self.navigator = Navigator(sensor_preset(self.sensors), reader, sim.physics_timestep,
                                   estimator_rate=sim.estimator_rate, num_envs=nb)
        self._views = ArenaViews(reader, self.datas)
        self._ctrl_views = [d.ctrl for d in self.datas]
        self._act_views = [d.act for d in self.datas]
        self._ctrl_cols = self.scene.actuator_idx.reshape(-1)
        self._ctrl_all = np.zeros((nb, self.model.nu))
        # the loop of mj_step over the arenas in one C call (None: the Python loop below); it
        # copies each arena's sensordata into one array, which the navigator then reads
        self._sensors_all = np.zeros((nb, self.model.nsensordata))
        self._stepper = arena_stepper(self.model, self.datas, self._ctrl_all, self._sensors_all)
        if self._stepper is not None:
            self._views.sensor_rows = self._sensors_all
        self._quad_rows = np.arange(nb * self.scene.n_quads).reshape(nb, -1)
        self._evader_rows = self._quad_rows[:, self.n:].reshape(-1)
        self.commands = CommandChain(self.task, sim.border_brake, sim.border_lag,
                                     sim.turn_ff_tau, sim.evader_ff_tau, nb)
        layer = make_filter(sim.safety, self.task)  # None: off
        self.safety = None if layer is None else layer.step  # at the policy step
        self.tick_safety = None if layer is None else layer.tick  # inside it
        self.tick_every = 0 if layer is None else layer.every * sim.control_every
        self.tick_lead = 0.0 if layer is None else layer.lead
        self._gravity = float(np.linalg.norm(self.model.opt.gravity))  # m/s^2
        g = self.controller.gains  # _predicted and _reference_pull in one C call (tick_compiled)
        self._tick_inputs = None if layer is None else compiled_tick_inputs(
            self.tick_lead, self._gravity, g.max_ref_error, g.omega_xy, g.along_frac)
        # the tick filter's last call, held until the next: where it changed a pursuer's
        # command [B, n], those quads' rows of the [B N] arrays, their set-points, and the path
        # velocities with them in place (None where it changed nothing)
        self._tick_on = np.zeros((nb, self.task.n_pursuers), dtype=bool)
        self._tick_rows = np.zeros(0, dtype=np.int64)
        self._tick_vals = np.zeros((0, 2))
        self._tick_path: np.ndarray | None = None
        self._tick_counted = np.zeros(nb, dtype=bool)  # this step already counted as engaged

    def _make_evaders_intangible(self) -> None:
        # In the rules a capture (D_cap = 0.35 m) precedes any contact (0.2 m), but inside one
        # policy step a pursuer can close from 0.36 m to contact before the capture is judged,
        # and the bump would knock both quads out of the sky.
        geoms = np.array([q.collision_geom_id for q in self.scene.quads])[self.n:]
        self.model.geom_contype[geoms] = 0
        self.model.geom_conaffinity[geoms] = 0

    def _geom_owner(self) -> np.ndarray:
        """Per geom: index of the quad it belongs to (pursuers first), -1 for the arena."""
        owner = np.full(self.model.ngeom, -1, dtype=np.int64)
        body_quad = np.full(self.model.nbody, -1, dtype=np.int64)
        for k, q in enumerate(self.scene.quads):
            for b in range(self.model.nbody):
                root = b
                while root not in (0, q.body_id, q.frame_body_id) and self.model.body_parentid[root]:
                    root = int(self.model.body_parentid[root])
                if root in (q.body_id, q.frame_body_id) and b != 0:
                    body_quad[b] = k
        owner[:] = body_quad[self.model.geom_bodyid]
        return owner

    # ---- the true state ----
    def true_states(self) -> np.ndarray:
        """True [B, N, 13] state of every quad (pos, quat wxyz, world vel, body angular vel)."""
        v = self._views
        qpos = np.concatenate(v.qpos)[v.qpos_idx]
        qvel = np.concatenate(v.qvel)[v.qvel_idx]
        return np.concatenate([qpos, qvel], axis=1).reshape(self.num_envs, -1, 13)

    def true_state(self, env: int = 0) -> np.ndarray:
        """True [N, 13] state of every quad of environment ``env``."""
        d = self.datas[env]
        return np.concatenate([d.qpos[self.scene.qpos_idx], d.qvel[self.scene.qvel_idx]], axis=1)

    # ---- resets ----
    def reset(self, idx: np.ndarray, frame: Frame, rngs: Sequence[np.random.Generator]) -> None:
        """Place the quads of the arenas ``idx`` at the episode's starts, in a flying start:
        as in 2D, where every agent moves at its speed from the first step, each quad in level
        flight (no drag: no tilt needed) at its first 2D velocity; then restart the estimator,
        controller and command chain there."""
        task = self.task
        if self.num_envs == 1:
            self.scene.reset_colours()
        target = gather_targets(frame.e_pos, frame.assignment)
        v_p = pursuer_velocity(frame.p_pos, frame.p_head, target, task)
        v_e = evader_step(frame.e_pos, frame.e_alive, frame.p_pos, frame.eta, task) - frame.e_pos
        seeds = []
        for b in idx:
            d = self.datas[b]
            mujoco.mj_resetData(self.model, d)
            self.scene.place(d, frame.p_pos[b], frame.p_head[b], frame.e_pos[b], task.altitude)
            d.qvel[self.scene.qvel_idx[:, 0:2]] = np.concatenate([v_p[b], v_e[b] / task.dt])
            mujoco.mj_forward(self.model, d)
            self._sensors_all[b] = d.sensordata  # what the stepper would have copied
            # sensor noise from a child stream: the environment's own stream stays the 2D model's
            seeds.append(int(rngs[b].bit_generator.seed_seq.spawn(1)[0].generate_state(1)[0]))
        self.navigator.reset(self._views if self.num_envs > 1 else self.data, seed=seeds, envs=idx)
        self._started = True
        rows = np.zeros((self.num_envs, self.scene.n_quads), dtype=bool)
        rows[idx] = True
        act = np.concatenate(self._act_views)[self._act_rows()]
        self.controller.reset(self.true_states().reshape(-1, 13), mask=rows.reshape(-1), thrust=act)
        self._greyed[idx] = False
        self.commands.reset(idx)
        self.alt_err[idx] = 0.0
        self.track_err[idx] = 0.0
        self.safety_steps[idx] = 0

    def _act_rows(self) -> np.ndarray:
        """Indices of every quad's four rotor states in the concatenated ``act`` of the arenas."""
        na = self.model.na
        return (self.scene.act_idx[None] + na * np.arange(self.num_envs)[:, None, None]).reshape(-1, 4)

    def _warning_count(self, env: int = 0) -> int:
        """MuJoCo's count of bad positions, velocities, accelerations (it then resets the data)."""
        w = self.datas[env].warning.number
        return int(w[_BADQPOS] + w[_BADQVEL] + w[_BADQACC])

    # ---- what the pursuers perceive: the estimate ----
    def perceived(self, frame: Frame) -> XY:
        """The estimated positions (the true ones before the estimator's first start)."""
        if not self._started:
            return frame.p_pos, frame.e_pos
        est_xy = self.navigator.state[:, :2].reshape(self.num_envs, -1, 2)
        return est_xy[:, : self.n], est_xy[:, self.n:]

    def perceived_before(self, frame: Frame, recorded: XY) -> XY:
        """The estimate extrapolated one policy step back along its estimated velocity (the 2D
        model's last displacement is its velocity times dt; an EKF velocity is less noisy
        than a difference of two noisy position estimates)."""
        if not self._started:
            return frame.p_pos, frame.e_pos
        state = self.navigator.state
        before = (state[:, :2] - self.task.dt * state[:, 7:9]).reshape(self.num_envs, -1, 2)
        return before[:, : self.n], before[:, self.n:]

    # ---- one policy step in MuJoCo ----
    def advance(self, frame: Frame, act: np.ndarray, target0: np.ndarray) -> Motion:
        """Command, fly ``physics_per_step`` physics steps, and read the true end state."""
        n = self.n
        head1 = step_heading(frame.p_head, act, self.task)
        true0 = self.true_states()
        ref_p, v_p, vel_path = self._path_commands(frame, head1, true0)
        contact, crashed = self._fly(frame.active, vel_path)
        state = self.true_states()
        crashed = crashed | self._crashed(state, frame.e_alive)
        # MuJoCo resets diverged data to the model's defaults: judge the step on the last true
        # positions (no motion) so that a crash never reads as a collision or capture
        state = np.where(crashed[:, None, None], true0, state)
        p1 = state[:, :n, :2]
        self._record_errors(frame.active, state[:, :n, 2], p1, ref_p + v_p * self.task.dt)
        e1 = np.where(frame.e_alive[..., None], state[:, n:, :2], frame.e_pos)  # captured: frozen
        return Motion(head1, p1, e1, contact, crashed)

    def _path_commands(self, frame: Frame, head1: np.ndarray, true0: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The 2D velocities from what the pursuers perceive (APF among the estimated positions,
        toward the estimated targets). Each quad tracks a reference that the 2D model's own
        functions advance with it: the controller's integral of the path velocity, stopped by
        the border at once as in 2D (the quad brakes and comes back to it; no offset remains).
        The pursuers repel each other from where they will be once their quads have answered
        (apf_lead s ahead at the estimated velocity): the 2D model answers at once, a quad not.
        Returns the pursuers' references [B, n, 2], their velocities [B, n, 2] and every
        quad's path velocity [B N, 2]; begins the command chain's step."""
        task, n, nb = self.task, self.n, self.num_envs
        est_p, est_e = self.perceived(frame)
        est_v = self.navigator.state[:, 7:9].reshape(nb, -1, 2)[:, :n]
        v_p = pursuer_velocity(est_p, head1, gather_targets(est_e, frame.assignment), task,
                               frame.has_target(), repulse_pos=est_p + self.sim.apf_lead * est_v)
        self._tick_counted = ~frame.active  # this step not yet counted as engaged
        if self.safety is not None:  # the commanded velocity, minimally changed to keep apart
            safe = self.safety(est_p, est_v, v_p)
            changed = np.any(safe != v_p, axis=(1, 2)) & frame.active
            self.safety_steps += changed
            self._tick_counted |= changed
            v_p = safe
        ref = self.controller.reference
        ref = true0[..., :2] if ref is None else ref.reshape(nb, -1, 2)
        ref_p, ref_e = ref[:, :n], ref[:, n:]
        v_p = (clamp_to_arena(ref_p + v_p * task.dt, task) - ref_p) / task.dt
        ref_e1 = evader_step(ref_e, frame.e_alive, true0[:, :n, :2], frame.eta, task)
        v_e = (ref_e1 - ref_e) / task.dt
        self.commands.begin_step(frame.p_head, head1, v_p, v_e)
        return ref_p, v_p, np.concatenate([v_p, v_e], axis=1).reshape(-1, 2)

    def _fly(self, active: np.ndarray, vel_path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The physics steps of one policy step for the ``active`` arenas; returns pursuer
        contacts [B] and divergences [B] (an arena that diverged is stepped no further)."""
        nb, nav = self.num_envs, self.navigator
        contact = np.zeros(nb, dtype=bool)
        crashed = np.zeros(nb, dtype=bool)
        live_idx = [int(b) for b in np.flatnonzero(active)]
        nav_data = self._views if nb > 1 else self.data
        live = self._only_live(live_idx)
        try:
            for k in range(self.physics_per_step):
                if k % self.sim.control_every == 0:
                    self._control(k, vel_path, live)
                stepped = live_idx
                diverged = self._physics_step(live_idx, contact)
                if len(stepped) == nb:
                    nav.step(nav_data)
                else:
                    mask = np.zeros(nb, dtype=bool)
                    mask[stepped] = True
                    nav.step(nav_data, mask)
                if diverged:  # MuJoCo reset the data: stop stepping that arena
                    crashed[diverged] = True
                    live_idx = [b for b in live_idx if b not in diverged]
                    if not live_idx:
                        break
                    live = self._only_live(live_idx)
                elif self.on_frame is not None:
                    self.on_frame()
        finally:
            nav.only_envs(None)  # outside the physics steps every arena's estimate
        return contact, crashed

    def _control(self, k: int, vel_path: np.ndarray, live: np.ndarray | None) -> None:
        """The controller's thrusts at physics step ``k`` for the ``live`` arenas (indices;
        None: all), which their next physics steps apply."""
        nb, nav = self.num_envs, self.navigator
        frac = (k + 0.5 * self.sim.control_every) / self.physics_per_step
        est = nav.state
        yaw_e = nav.yaw_of(self._evader_rows).reshape(nb, -1)  # the evaders hold theirs
        sp = self.commands.setpoints(frac, est[:, :2], est[:, 7:9], yaw_e, live)
        if self.tick_safety is not None:
            vel_path = self._tick_filter(k, sp.vel_xy, vel_path, live)
        rows = None  # every quad, or only those of the live arenas (the others stand still)
        if live is not None:
            rows = self._quad_rows[live].reshape(-1)
        thrust = self.controller.thrusts(est, sp.vel_xy, sp.yaw, sp.yaw_rate, self.task.altitude,
                                         acc_xy_ff=sp.acc_xy_ff, path_vel_xy=vel_path, rows=rows)
        # written to each live arena's MjData just before its physics step (_step_arenas)
        self._ctrl_all[:, self._ctrl_cols] = thrust.reshape(nb, -1)

    def _only_live(self, live_idx: list[int]) -> np.ndarray | None:
        """The live arenas as indices, or None when every arena is live; the navigator's
        estimate is renewed for them only from now on (:meth:`Navigator.only_envs`)."""
        live = None if len(live_idx) == self.num_envs else np.asarray(live_idx, dtype=np.int64)
        self.navigator.only_envs(live)
        return live

    def _tick_filter(self, k: int, vel_sp: np.ndarray, vel_path: np.ndarray,
                     live: np.ndarray | None = None) -> np.ndarray:
        """The tick filter on the pursuers' velocity set-points ``vel_sp`` [B N, 2] (in place)
        every ``tick_every`` physics steps (always at the step's first), from the estimate;
        its commands are held in between. Returns the path velocities [B N, 2]: ``vel_path``,
        or a copy with the filtered quads' set-points in place, so that their references move
        with them (``vel_path`` is the same for every tick of a step). ``live``: the arenas
        to filter (indices; default all), the others' quads unchanged."""
        if k % self.tick_every == 0:
            nb, n = self.num_envs, self.n
            envs = slice(None) if live is None else live
            want = vel_sp.reshape(nb, -1, 2)[envs, :n]
            est = self.navigator.state.reshape(nb, -1, self.navigator.state.shape[-1])[envs, :n]
            if self._tick_inputs is not None:
                ref = self.controller.reference
                ref = None if ref is None else ref.reshape(nb, -1, 2)[envs, :n]
                pos, vel, pull = self._tick_inputs(est, ref, want)
            else:
                pos, vel = self._predicted(est)
                pull = self._reference_pull(est[..., :2], want, envs)
            safe = self.tick_safety(pos, vel, want, pull)
            self._tick_on = np.zeros((nb, n), dtype=bool)
            self._tick_on[envs] = np.any(safe != want, axis=-1)
            engaged = self._tick_on.any(axis=1)
            self.safety_steps += engaged & ~self._tick_counted
            self._tick_counted |= engaged
            arena, quad = np.nonzero(self._tick_on)
            self._tick_rows = arena * self.scene.n_quads + quad
            self._tick_vals = safe[np.nonzero(self._tick_on[envs])]
            self._tick_path = None
            if len(self._tick_rows):
                self._tick_path = vel_path.copy()
                self._tick_path[self._tick_rows] = self._tick_vals
        if self._tick_path is None:
            return vel_path
        vel_sp[self._tick_rows] = self._tick_vals
        return self._tick_path

    def _predicted(self, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Estimated positions and velocities [..., 2] of the states [..., 13] ``tick_lead`` s
        ahead at the horizontal acceleration of the present tilt (what a quad does before a
        new command acts: its attitude and motors lag)."""
        lead, pos, vel = self.tick_lead, est[..., :2], est[..., 7:9]
        if lead <= 0:
            return pos, vel
        w, x, y, z = (est[..., k] for k in range(3, 7))
        up = np.maximum(1.0 - 2.0 * (x * x + y * y), 0.5)  # z of the body z-axis
        # thrust balancing gravity: horizontal acceleration g * (body z)_xy / (body z)_z
        acc = np.stack([2.0 * (x * z + w * y), 2.0 * (y * z - w * x)], axis=-1) * (
            self._gravity / up)[..., None]
        return pos + vel * lead + 0.5 * acc * lead**2, vel + acc * lead

    def _reference_pull(self, pos: np.ndarray, vel_sp: np.ndarray,
                        envs: slice | np.ndarray = slice(None)) -> np.ndarray:
        """The controller's acceleration toward its reference [B, n, 2] (m/s^2) for pursuers
        at ``pos`` with set-points ``vel_sp`` [B, n, 2] (as the control law computes it: the
        reference error clipped to ``max_ref_error``, softer along the set-point); of the
        arenas ``envs`` (default all)."""
        g, nb, n = self.controller.gains, self.num_envs, self.n
        ref = self.controller.reference
        if ref is None:
            return np.zeros_like(pos)
        err = ref.reshape(nb, -1, 2)[envs, :n] - pos
        norm = np.linalg.norm(err, axis=-1, keepdims=True)
        err = err * np.minimum(1.0, g.max_ref_error / np.maximum(norm, 1e-9))
        speed = np.linalg.norm(vel_sp, axis=-1, keepdims=True)
        u = vel_sp / np.maximum(speed, 1e-9) * np.minimum(1.0, speed / 0.1)
        along = np.sum(err * u, axis=-1, keepdims=True) * u
        return g.omega_xy**2 * (err - along + g.along_frac * along)

    def _physics_step(self, live_idx: list[int], contact: np.ndarray) -> list[int]:
        """One ``mj_step`` of every live arena (on ``threads`` threads, each a contiguous share
        of them: the arenas are independent, so the result is the same); marks pursuer
        contacts in ``contact`` [B] and returns the arenas that diverged, in order."""
        if self._pool is None or len(live_idx) < 2:
            return self._step_arenas(live_idx, contact)
        shares = [list(c) for c in np.array_split(live_idx, min(self.threads, len(live_idx)))]
        others = [self._pool.submit(self._step_arenas, c, contact) for c in shares[1:]]
        diverged = self._step_arenas(shares[0], contact)
        for f in others:
            diverged += f.result()
        return diverged

    def _step_arenas(self, arenas: Sequence[int], contact: np.ndarray) -> list[int]:
        """One ``mj_step`` of each of ``arenas`` with its last control tick's thrusts; marks
        pursuer contacts in ``contact`` and returns the arenas that diverged, in order."""
        half_dt = 0.5 * self.sim.physics_timestep
        if self._stepper is None:
            return self._step_arenas_py(arenas, contact, half_dt)
        idx = np.asarray(arenas, dtype=np.int32)
        diverged = self._stepper.step(idx, half_dt)
        touched = self._stepper.touched
        hit = idx[touched[idx] != 0]  # this share's arenas only: others may be on other threads
        if len(hit):  # contacts: rare, most steps none
            touched[hit] = 0
            for b in hit:
                if not contact[b]:
                    contact[b] = self._pursuer_contact(int(b))
        return diverged

    def _step_arenas_py(self, arenas: Sequence[int], contact: np.ndarray, half_dt: float
                        ) -> list[int]:
        """:meth:`_step_arenas` in Python (where the C loop could not be compiled)."""
        model, ctrl, ctrl_views = self.model, self._ctrl_all, self._ctrl_views
        diverged = []
        for b in arenas:
            b = int(b)
            d = self.datas[b]
            ctrl_views[b][:] = ctrl[b]  # the last control tick's thrusts
            t0 = d.time
            if t0 == 0.0:  # first step of an episode: count MuJoCo's warnings
                w0 = self._warning_count(b)
                mujoco.mj_step(model, d)
                bad = self._warning_count(b) > w0
            else:  # a divergence resets the data, and with it the time, to 0 (+ 1 step)
                mujoco.mj_step(model, d)
                bad = d.time < t0 + half_dt
            if bad:
                diverged.append(b)
            elif d.ncon and not contact[b]:
                contact[b] = self._pursuer_contact(b)
        return diverged

    def close(self) -> None:
        """Stop the physics threads (if any); the object steps on one thread afterwards."""
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool, self.threads = None, 1

    def _record_errors(self, active: np.ndarray, z: np.ndarray, p1: np.ndarray,
                       goal: np.ndarray) -> None:
        """Altitude and tracking errors of the step of the ``active`` environments [B] bool,
        each as one environment computes it (numpy's mean over a row is the same alone or in a
        stack of rows; tested)."""
        idx = np.flatnonzero(active)
        if len(idx):
            self.alt_err[idx] = np.mean(np.abs(z[idx] - self.task.altitude), axis=1)
            self.track_err[idx] = np.mean(np.linalg.norm(p1[idx] - goal[idx], axis=-1), axis=1)

    def _pursuer_contact(self, env: int = 0) -> bool:
        d = self.datas[env]
        con = d.contact
        g1 = self._owner[con.geom1[: d.ncon]]
        g2 = self._owner[con.geom2[: d.ncon]]
        both = (g1 >= 0) & (g2 >= 0) & (g1 < self.n) & (g2 < self.n) & (g1 != g2)
        return bool(both.any())

    def _crashed(self, state: np.ndarray, e_alive: np.ndarray) -> np.ndarray:
        """Per environment [B]: a non-finite state, a flipped quad or one that fell (alive ones)."""
        finite = np.isfinite(state).all(axis=(1, 2))
        with np.errstate(invalid="ignore"):
            q = state[..., 3:7]
            # z component of the body z-axis in the world: 1 - 2 (qx^2 + qy^2)
            up = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
            alive_quads = np.concatenate([np.ones((self.num_envs, self.n), dtype=bool),
                                          e_alive], axis=1)
            tilted = (up < self._cos_tilt) & alive_quads
            fell = (np.abs(state[..., 2] - self.task.altitude) > self.sim.crash_altitude_error
                    ) & alive_quads
        return ~finite | tilted.any(axis=1) | fell.any(axis=1)

    # ---- after the episode's rules ----
    def step_info(self, frame: Frame) -> dict[str, Any]:
        """Greys the newly captured evaders (B = 1: one model, shared colours) and reports the
        step's ``altitude_error`` and ``tracking_error`` (m; floats when B = 1) and each
        episode's ``safety_steps`` so far ([B] ints: policy steps whose pursuer commands the
        safety layer changed)."""
        if self.num_envs == 1:
            newly = ~frame.e_alive[0] & ~self._greyed[0]
            for k in np.flatnonzero(newly):
                self.scene.set_captured(int(k))
            self._greyed[0] |= newly
        return {"altitude_error": self.altitude_error, "tracking_error": self.tracking_error,
                "safety_steps": self.safety_steps.copy()}

    @property
    def altitude_error(self) -> float | np.ndarray:
        """Mean |z - altitude| of the pursuers over the last step, m (a float when B = 1)."""
        return float(self.alt_err[0]) if self.num_envs == 1 else self.alt_err.copy()

    @property
    def tracking_error(self) -> float | np.ndarray:
        """Mean distance of the pursuers from their 2D commands after the last step, m."""
        return float(self.track_err[0]) if self.num_envs == 1 else self.track_err.copy()
