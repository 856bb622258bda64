"""The fast batched 2D pursuit model (docs/design.md §3 to §6): ``B`` environments as ``[B, ...]`` arrays.

The paper's kinematics (:class:`Kinematics2D`): every pursuer integrates its heading and flies
its APF velocity, every alive evader its path, for one policy step at once. ``Pursuit2D`` is
the task's episode (:class:`~mamtp_mj.episode.PursuitEpisode`: swept captures and collisions,
the reward of Eq. 5 to 7, reassignment, outcomes, auto-reset) driving these kinematics.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mamtp_mj.episode import XY, Frame, Motion, PursuitEpisode, Seed, env_generators
from mamtp_mj.rules.evaders import evader_step
from mamtp_mj.rules.motion import pursuer_step
from mamtp_mj.task import TaskConfig

__all__ = ["Kinematics2D", "Pursuit2D", "env_generators"]


def check_num_envs(num_envs: int) -> int:
    """``num_envs`` as an int, or a one-line ``ValueError`` when it is below 1."""
    if int(num_envs) < 1:
        raise ValueError(f"num_envs={num_envs} is not allowed: must be at least 1")
    return int(num_envs)


class Kinematics2D:
    """The paper's 2D model as a :class:`~mamtp_mj.episode.Dynamics`: agents move at their
    commanded velocity at once, and the pursuers perceive the true positions."""

    def __init__(self, task: TaskConfig, num_envs: int = 1) -> None:
        self.task = task
        self.num_envs = check_num_envs(num_envs)

    def reset(self, idx: np.ndarray, frame: Frame, rngs: Sequence[np.random.Generator]) -> None:
        """Nothing to do: the 2D state is the episode's."""

    def state_dict(self, rows: slice | None = None) -> dict[str, Any]:
        """No state of its own (the 2D state is the episode's)."""
        return {}

    def load_state_dict(self, state: dict[str, Any], rows: slice | None = None) -> None:
        """Nothing to restore."""

    def advance(self, frame: Frame, act: np.ndarray, target0: np.ndarray) -> Motion:
        """Heading integration + APF for the pursuers, the path for the alive evaders."""
        head1, _, p1 = pursuer_step(frame.p_pos, frame.p_head, act, target0, self.task,
                                    frame.has_target())
        e1 = evader_step(frame.e_pos, frame.e_alive, frame.p_pos, frame.eta, self.task)
        none = np.zeros(self.num_envs, dtype=bool)
        return Motion(head1, p1, e1, none, none)

    def perceived(self, frame: Frame) -> XY:
        """The true positions."""
        return frame.p_pos, frame.e_pos

    def perceived_before(self, frame: Frame, recorded: XY) -> XY:
        """The positions the episode recorded one policy step ago."""
        return recorded

    def step_info(self, frame: Frame) -> dict[str, Any]:
        """No extra ``info`` entries."""
        return {}


class Pursuit2D(PursuitEpisode):
    """``B`` independent 2D pursuit environments stepped together: the task's episode
    (:class:`~mamtp_mj.episode.PursuitEpisode`, its ``reset`` / ``step`` / ``observe`` contract)
    with the paper's :class:`Kinematics2D`. ``seed`` as in :func:`env_generators`."""

    def __init__(self, task: TaskConfig, num_envs: int = 1, seed: Seed = None,
                 auto_reset: bool = True) -> None:
        super().__init__(task, Kinematics2D(task, num_envs), seed, auto_reset)
