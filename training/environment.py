"""The training environment: the task's episode on the paper's 2D kinematics, and the training aids.

The simulators (``Pursuit2D``, ``Pursuit3D``) take no training-only argument; the trainer
builds its environment here from a :class:`~mamtp.training.config.TrainConfig`:
``collision_margin`` (m) widens the centre distance at which two pursuers collide to
``body_diameter + collision_margin`` (an episode option, ``PursuitEpisode.collision_distance``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from mamtp.training.config import TrainConfig

from mamtp_mj.episode import PursuitEpisode
from mamtp_mj.sim2d.pursuit2d import Kinematics2D
from mamtp_mj.task import TaskConfig

EnvSeed = int | Sequence[int] | Sequence[np.random.Generator]


def training_env(cfg: TrainConfig, task: TaskConfig, num_envs: int, seed: EnvSeed
                 ) -> PursuitEpisode:
    """``num_envs`` auto-resetting training environments seeded ``seed`` (as ``Pursuit2D``)."""
    return PursuitEpisode(task, Kinematics2D(task, num_envs), seed=seed,
                          collision_distance=task.body_diameter + cfg.collision_margin)


def training_env_fn(cfg: TrainConfig) -> Callable[[TaskConfig, int, EnvSeed], PursuitEpisode]:
    """``env_fn(task, num_envs, seed)`` of the training environments (:func:`training_env`)."""

    def env_fn(task: TaskConfig, num_envs: int, env_seed: EnvSeed) -> PursuitEpisode:
        return training_env(cfg, task, num_envs, env_seed)

    return env_fn
