"""The command chain: one 2D policy step turned into set-points for every quad's controller.

The 2D model answers a heading-rate command at once; a quadrotor does not. Between two policy
steps the chain gives the tracking controller, at each control tick, for every quad:
- a velocity set-point: the pursuers' heading interpolated across the step
  (:func:`mamtp.controllers.tracking.policy_setpoints`), the evaders' path velocity, each braked in
  time before the arena border (a quad cannot stop dead as the 2D model does);
- a yaw and yaw-rate set-point;
- a centripetal acceleration feed-forward from the low-passed turn rate: a sustained turn gets
  it in full, a policy that alternates left and right every step gets none.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from mamtp.controllers.tracking import heading_change, turned_setpoints

from mamtp_mj.rules.motion import wrap_angle
from mamtp_mj.sim3d.commands_compiled import SetpointArrays, compiled_brake, compiled_setpoints
from mamtp_mj.task import TaskConfig


class Setpoints(NamedTuple):
    """Controller set-points for all N quads (pursuers first), SI units."""

    vel_xy: np.ndarray  # [N, 2] m/s
    yaw: np.ndarray  # [N] rad
    yaw_rate: np.ndarray  # [N] rad/s
    acc_xy_ff: np.ndarray  # [N, 2] m/s^2


class CommandChain:
    """Border braking and turn feed-forward for ``n`` pursuers and ``m`` evaders (in each of
    ``num_envs`` environments: every array is then over B x N quads, environment after
    environment, and every operation is per quad).

    ``border_brake`` (m/s^2) is the deceleration planned toward the border, ``border_lag`` (s)
    how late a quad answers a braking set-point; ``turn_ff_tau`` / ``evader_ff_tau`` (s) are the
    low-pass time constants of the pursuers' and evaders' turn rates (0: no low-pass).
    """

    def __init__(self, task: TaskConfig, border_brake: float, border_lag: float,
                 turn_ff_tau: float, evader_ff_tau: float, num_envs: int = 1) -> None:
        self.task = task
        self.n, self.m = task.n_pursuers, task.n_evaders
        self.num_envs = num_envs
        self.border_brake = border_brake
        self.border_lag = border_lag
        # per policy step, the low-pass of the turn rates keeps this much of the old value
        tau = np.repeat([turn_ff_tau, evader_ff_tau], [self.n, self.m])
        self._ff_keep = np.exp(-task.dt / np.maximum(tau, 1e-12))
        self._turn_lp = np.zeros((num_envs, self.n + self.m))
        self._e_dir = np.zeros((num_envs, self.m))
        self._has_dir = np.zeros(num_envs, dtype=bool)
        self._held: Setpoints | None = None  # the set-points of a call over some environments
        limit = task.arena_radius - task.body_radius
        self._brake = compiled_brake(limit, border_lag, border_brake)
        # the whole of _setpoints in C (commands_compiled), with that braking
        self._fused = None if self._brake is None else compiled_setpoints(limit, border_lag,
                                                                          border_brake)
        self.reset()

    def reset(self, envs: np.ndarray | None = None) -> None:
        """Forget the turn history (a new episode; of the environments ``envs``, default all)."""
        sel = slice(None) if envs is None else envs
        self._turn_lp[sel] = 0.0
        self._e_dir[sel] = 0.0
        self._has_dir[sel] = False
        self._step: tuple[np.ndarray, ...] | None = None

    def begin_step(self, head0: np.ndarray, head1: np.ndarray, v_p: np.ndarray,
                   v_e: np.ndarray) -> None:
        """Start a policy step: pursuer headings [n] before and after (rad), the pursuers' 2D
        velocities [n, 2] and the evaders' path velocities [m, 2] (m/s); over B environments
        [B, n], [B, n, 2], [B, m, 2]."""
        dt, b = self.task.dt, self.num_envs
        head0, head1 = np.reshape(head0, (b, self.n)), np.reshape(head1, (b, self.n))
        v_p, v_e = np.reshape(v_p, (b, self.n, 2)), np.reshape(v_e, (b, self.m, 2))
        rate_p = wrap_angle(head1 - head0) / dt
        # an evader's turn rate: how its path velocity turned since the last step
        e_dir = np.arctan2(v_e[..., 1], v_e[..., 0])
        moving = np.linalg.norm(v_e, axis=-1) > 1e-6
        seen = self._has_dir[:, None]
        rate_e = np.where(moving & seen, wrap_angle(e_dir - self._e_dir) / dt, 0.0)
        self._e_dir = np.where(moving | ~seen, e_dir, self._e_dir)
        self._has_dir[:] = True
        rate = np.concatenate([rate_p, rate_e], axis=1)
        self._turn_lp = self._ff_keep * self._turn_lp + (1.0 - self._ff_keep) * rate
        head0 = head0.reshape(-1)
        delta = heading_change(head0, head1.reshape(-1))  # the same at every tick of the step
        self._step = (head0, delta, delta / dt, v_p.reshape(-1, 2), v_e)

    def setpoints(self, frac: float, est_xy: np.ndarray, est_vel_xy: np.ndarray,
                  evader_yaw: np.ndarray, envs: np.ndarray | None = None) -> Setpoints:
        """Set-points at fraction ``frac`` of the step, from the estimated positions and
        velocities [N, 2] and the evaders' estimated yaw [m] (they hold it); over B
        environments [B x N, 2] and [B x m], environment after environment. ``envs``
        (indices): only these environments' rows are computed (each as in the full call), the
        others' left as the last such call left them."""
        if envs is None:
            return self._setpoints(frac, est_xy, est_vel_xy, evader_yaw, slice(None))
        n_all, b = self.n + self.m, self.num_envs
        quads = (envs[:, None] * n_all + np.arange(n_all)).reshape(-1)
        sp = self._setpoints(frac, est_xy[quads], est_vel_xy[quads],
                             np.reshape(evader_yaw, (b, self.m))[envs], envs)
        if self._held is None:
            self._held = Setpoints(np.zeros((b * n_all, 2)), np.zeros(b * n_all),
                                   np.zeros(b * n_all), np.zeros((b * n_all, 2)))
        for full, part in zip(self._held, sp, strict=True):
            full[quads] = part
        return self._held

    def _setpoints(self, frac: float, est_xy: np.ndarray, est_vel_xy: np.ndarray,
                   evader_yaw: np.ndarray, envs: slice | np.ndarray) -> Setpoints:
        """:meth:`setpoints` of the environments ``envs`` (a slice of all, or indices), the
        estimates already theirs."""
        assert self._step is not None, "begin_step() first"
        head0, delta, rate, v_p, v_e = self._step
        if not isinstance(envs, slice):
            pursuers = (envs[:, None] * self.n + np.arange(self.n)).reshape(-1)
            head0, delta, rate, v_p = head0[pursuers], delta[pursuers], rate[pursuers], v_p[pursuers]
        v_e, turn = v_e[envs], self._turn_lp[envs].reshape(-1)
        b, n = len(v_e), self.n
        if self._fused is not None and isinstance(frac, float):  # one C call, bit for bit
            f = min(max(frac, 0.0), 1.0)
            angle = (f - 0.5) * rate * self.task.dt  # the velocity's turn, as turned_setpoints
            arrays = SetpointArrays(np.cos(angle), np.sin(angle), v_p, head0, delta, rate, v_e,
                                    turn, np.reshape(evader_yaw, (b, self.m)), est_xy,
                                    est_vel_xy)
            return Setpoints(*self._fused(b, n, self.m, f, arrays))
        vel_sp, yaw_sp, yaw_rate = turned_setpoints(head0, delta, rate, v_p, frac, self.task.dt)
        wanted = np.concatenate([vel_sp.reshape(b, n, 2), v_e], axis=1).reshape(-1, 2)
        brake = self.brake_at_border if self._brake is None else self._brake
        vel = brake(est_xy, est_vel_xy, wanted)
        acc_ff = np.empty((b * (n + self.m), 2))
        acc_ff[:, 0] = -turn * vel[:, 1]
        acc_ff[:, 1] = turn * vel[:, 0]
        yaw = np.concatenate([yaw_sp.reshape(b, n), np.reshape(evader_yaw, (b, self.m))], axis=1)
        rate = np.concatenate([yaw_rate.reshape(b, n), np.zeros((b, self.m))], axis=1)
        return Setpoints(vel, yaw.reshape(-1), rate.reshape(-1), acc_ff)

    def brake_at_border(self, xy: np.ndarray, vel_now: np.ndarray, vel: np.ndarray) -> np.ndarray:
        """Velocity set-points [N, 2] whose outward radial part is at most sqrt(2 a d), d the
        distance to the usable border less what the quad covers in ``border_lag`` s at its
        present outward speed, a = ``border_brake``: the quad brakes in time not to fly out.
        (The chain calls its compiled twin, ``commands_compiled``, the same bit for bit.)"""
        limit = self.task.arena_radius - self.task.body_radius
        r = np.linalg.norm(xy, axis=1)
        out = xy / np.maximum(r, 1e-9)[:, None]
        v_out = np.sum(vel * out, axis=1)
        v_now = np.maximum(np.sum(vel_now * out, axis=1), 0.0)
        room = np.maximum(limit - r - v_now * self.border_lag, 0.0)
        allowed = np.sqrt(2.0 * self.border_brake * room)
        excess = np.maximum(v_out - allowed, 0.0)
        return vel - excess[:, None] * out
