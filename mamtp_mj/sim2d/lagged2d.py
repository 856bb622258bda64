"""A training aid: the 2D model whose agents answer their velocity commands with a first-order lag.

The paper's 2D model (``Pursuit2D``) moves every agent at its commanded velocity at once. A
quadrotor needs a few tenths of a second to turn its velocity, and a policy trained on instant
response leans on it: it steers pursuers past each other at the edge of the APF's reach and
turns full left and full right on alternate steps (docs/pursuit3d.md). ``LaggedKinematics2D``
is a dynamics for the task's episode that changes only the motion (the observation, reward,
captures, collisions and allocation are the episode's): each agent's velocity follows the 2D
command (heading + APF for a pursuer, its path for an evader) with time constant
``velocity_lag`` s,

    v <- v + (1 - exp(-dt / tau)) (v_cmd - v),    p <- clamp_to_arena(p + v dt),

starting from the first command (a flying start, as in Pursuit3D). With ``apf_lead`` > 0 the
pursuers repel each other from their positions predicted ``apf_lead`` s ahead, as Pursuit3D's
command chain does (``SimConfig.apf_lead``). It is selected for training by
``TrainConfig.velocity_lag`` (and ``apf_lead``); evaluation always uses the task's own model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from mamtp_mj.episode import Frame, Motion, PursuitEpisode, Seed
from mamtp_mj.rules.evaders import evader_step
from mamtp_mj.rules.motion import clamp_to_arena, pursuer_velocity, step_heading
from mamtp_mj.sim2d.pursuit2d import Kinematics2D
from mamtp_mj.task import TaskConfig


class LaggedKinematics2D(Kinematics2D):
    """The 2D kinematics with a first-order velocity lag of ``velocity_lag`` s on every agent
    (a :class:`~mamtp_mj.episode.Dynamics`); ``p_vel`` / ``e_vel`` [B, n|m, 2] m/s: the
    velocities flown in the last step."""

    def __init__(self, task: TaskConfig, num_envs: int = 1, velocity_lag: float = 0.2,
                 apf_lead: float = 0.0) -> None:
        for name, value in (("velocity_lag", velocity_lag), ("apf_lead", apf_lead)):
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"{name}={value!r} is not allowed: must be >= 0 s")
        super().__init__(task, num_envs)
        self.velocity_lag = float(velocity_lag)
        self.apf_lead = float(apf_lead)
        self._gain = 1.0 if velocity_lag == 0 else 1.0 - math.exp(-task.dt / velocity_lag)
        self.p_vel = np.zeros((self.num_envs, task.n_pursuers, 2))
        self.e_vel = np.zeros((self.num_envs, task.n_evaders, 2))

    def reset(self, idx: np.ndarray, frame: Frame, rngs: Sequence[np.random.Generator]) -> None:
        """From rest: an episode's first step (``frame.fresh``) flies the command at once."""
        self.p_vel[idx] = 0.0
        self.e_vel[idx] = 0.0

    def state_dict(self, rows: slice | None = None) -> dict[str, Any]:
        """The velocities [rows, n|m, 2] m/s of the environments ``rows`` (copies)."""
        rows = slice(None) if rows is None else rows
        return {"p_vel": np.array(self.p_vel[rows]), "e_vel": np.array(self.e_vel[rows])}

    def load_state_dict(self, state: dict[str, Any], rows: slice | None = None) -> None:
        """Put a :meth:`state_dict` into the environments ``rows``."""
        rows = slice(None) if rows is None else rows
        for name in ("p_vel", "e_vel"):
            mine = getattr(self, name).copy()
            mine[rows] = np.asarray(state[name])
            setattr(self, name, mine)

    def advance(self, frame: Frame, act: np.ndarray, target0: np.ndarray) -> Motion:
        """Each velocity one lag step toward its 2D command, then the position along it."""
        task = self.task
        p_pos, e_pos, e_alive = frame.p_pos, frame.e_pos, frame.e_alive
        head1 = step_heading(frame.p_head, act, task)
        v_cmd = pursuer_velocity(p_pos, head1, target0, task, frame.has_target(),
                                 repulse_pos=p_pos + self.apf_lead * self.p_vel)
        e_cmd = (evader_step(e_pos, e_alive, p_pos, frame.eta, task) - e_pos) / task.dt
        gain = np.where(frame.fresh, 1.0, self._gain)[:, None, None]
        p1 = clamp_to_arena(p_pos + (self.p_vel + gain * (v_cmd - self.p_vel)) * task.dt, task)
        e_vel = self.e_vel + gain * (e_cmd - self.e_vel)
        e1 = np.where(e_alive[..., None], clamp_to_arena(e_pos + e_vel * task.dt, task), e_pos)
        # the velocity that was flown (the border took away its outward part)
        self.p_vel = (p1 - p_pos) / task.dt
        self.e_vel = (e1 - e_pos) / task.dt
        none = np.zeros(self.num_envs, dtype=bool)
        return Motion(head1, p1, e1, none, none)


class LaggedPursuit2D(PursuitEpisode):
    """The task's episode with :class:`LaggedKinematics2D` (``velocity_lag`` s, ``apf_lead`` s);
    ``p_vel``, ``e_vel``, ``velocity_lag`` and ``apf_lead`` are the dynamics'."""

    def __init__(self, task: TaskConfig, num_envs: int = 1, seed: Seed = None,
                 auto_reset: bool = True, velocity_lag: float = 0.2, apf_lead: float = 0.0) -> None:
        self.lag = LaggedKinematics2D(task, num_envs, velocity_lag, apf_lead)
        super().__init__(task, self.lag, seed, auto_reset)
        self.velocity_lag, self.apf_lead = self.lag.velocity_lag, self.lag.apf_lead

    @property
    def p_vel(self) -> np.ndarray:
        """[B, n, 2] m/s: the pursuers' present velocity."""
        return self.lag.p_vel

    @property
    def e_vel(self) -> np.ndarray:
        """[B, m, 2] m/s: the evaders' present velocity."""
        return self.lag.e_vel
