"""Pursuit3D: the pursuit task flown by MuJoCo quadrotors (docs/design.md §1 and §8).

The task's episode (:class:`~mamtp_mj.episode.PursuitEpisode`: initial state, swept captures
and collisions, reward, reassignment, outcomes) is the 2D model's own; what differs is its
dynamics, :class:`~mamtp_mj.sim3d.quadrotors.Quadrotors` (physics, controller, sensors,
estimator: the pursuers perceive the estimate, the rules judge the true state).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from mamtp_mj.episode import PursuitEpisode
from mamtp_mj.sim3d.quadrotors import Quadrotors, SimConfig
from mamtp_mj.task import TaskConfig

__all__ = ["Pursuit3D", "SimConfig"]


class Pursuit3D(PursuitEpisode):
    """``num_envs`` = B pursuit environments in MuJoCo with the ``Pursuit2D`` contract.

    ``reset()`` -> observations ``[B, n, obs_dim]``; ``step(actions [B, n], or [n] when B = 1)``
    -> ``(obs, reward [B, n], terminated [B], truncated [B], info)``; ``info`` as in 2D plus
    ``altitude_error`` (mean |z - altitude| of the pursuers over the step, m) and
    ``tracking_error`` (mean distance between each pursuer's true end-of-step position and
    where its 2D command would have put it, m): floats when B = 1, arrays [B] otherwise. Never
    raises mid-episode: a simulation failure is the outcome ``crash``.

    ``auto_reset`` as in ``Pursuit2D`` (off by default: ended environments stay ended until
    :meth:`reset` or :meth:`reset_envs`). Environment b's episode is that of a single
    ``Pursuit3D`` seeded ``seed[b]`` (its own generator, its own sensor-noise streams),
    whatever B. ``frame_hook`` (called with this environment after every physics step, for
    rendering) and the greying of captured evaders need B = 1. ``threads``: the arenas' physics
    steps share this many threads (the same episodes; :meth:`close` stops them). ``visual``:
    the model keeps the geoms that only show, for rendering ``model`` (default: only with a
    ``frame_hook``; the physics is the same either way, bit for bit). The dynamics' scene,
    model, data, controller, navigator and command chain are attributes of the same names.
    """

    def __init__(self, task: TaskConfig, seed: int | Sequence[int] | None = None,
                 sensors: str = "rtk", sim: SimConfig | None = None,
                 frame_hook: Callable[[Pursuit3D], None] | None = None,
                 num_envs: int = 1, auto_reset: bool = False, threads: int = 1,
                 visual: bool | None = None) -> None:
        on_frame = None if frame_hook is None else (lambda: frame_hook(self))
        self.quads = q = Quadrotors(task, num_envs, sensors, sim, on_frame, threads, visual)
        self.frame_hook = frame_hook
        self.sim, self.sensors, self.physics_per_step = q.sim, q.sensors, q.physics_per_step
        self.scene, self.model, self.datas, self.data = q.scene, q.model, q.datas, q.data
        self.controller, self.navigator, self.commands = q.controller, q.navigator, q.commands
        super().__init__(task, q, seed, auto_reset)

    def close(self) -> None:
        """Stop the physics threads, if any."""
        self.quads.close()

    @property
    def altitude_error(self) -> float | np.ndarray:
        """Mean |z - altitude| of the pursuers over the last step, m (a float when B = 1)."""
        return self.quads.altitude_error

    @property
    def tracking_error(self) -> float | np.ndarray:
        """Mean distance of the pursuers from their 2D commands after the last step, m."""
        return self.quads.tracking_error

    def true_states(self) -> np.ndarray:
        """True [B, N, 13] state of every quad (pos, quat wxyz, world vel, body angular vel)."""
        return self.quads.true_states()

    def true_state(self, env: int = 0) -> np.ndarray:
        """True [N, 13] state of every quad of environment ``env``."""
        return self.quads.true_state(env)

    def _pursuer_contact(self, env: int = 0) -> bool:
        """Whether two pursuers of arena ``env`` touch now (MuJoCo contacts)."""
        return self.quads._pursuer_contact(env)

    def step(self, actions: np.ndarray):
        a = np.asarray(actions, dtype=np.float64)
        if self.num_envs == 1 and a.shape == (self.n,):
            a = a[None]
        return super().step(a)
