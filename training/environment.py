"""The training environment: the task's episode, a 2D dynamics, and the training aids.

The simulators (``Pursuit2D``, ``LaggedPursuit2D``, ``Pursuit3D``) take no training-only
argument; the trainer builds its environment here from a :class:`~mamtp.training.config.TrainConfig`:

* ``collision_margin`` (m) widens the centre distance at which two pursuers collide to
  ``body_diameter + collision_margin`` (an episode option, ``PursuitEpisode.collision_distance``);
* ``velocity_lag`` / ``apf_lead`` (s) > 0 select the lagged 2D dynamics (which with no lag
  is the paper's model, so ``apf_lead`` alone still acts); otherwise the paper's kinematics.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
from mamtp.training.config import TrainConfig

from mamtp_mj.episode import Dynamics, PursuitEpisode
from mamtp_mj.sim2d.lagged2d import LaggedKinematics2D
from mamtp_mj.sim2d.pursuit2d import Kinematics2D
from mamtp_mj.task import TaskConfig

EnvSeed = int | Sequence[int] | Sequence[np.random.Generator]


def training_dynamics(cfg: TrainConfig, task: TaskConfig, num_envs: int) -> Dynamics:
    """The 2D dynamics the config trains on."""
    if cfg.velocity_lag > 0 or cfg.apf_lead > 0:
        return LaggedKinematics2D(task, num_envs, velocity_lag=cfg.velocity_lag,
                                  apf_lead=cfg.apf_lead)
    return Kinematics2D(task, num_envs)


def training_env(cfg: TrainConfig, task: TaskConfig, num_envs: int, seed: EnvSeed
                 ) -> PursuitEpisode:
    """``num_envs`` auto-resetting training environments seeded ``seed`` (as ``Pursuit2D``)."""
    return PursuitEpisode(task, training_dynamics(cfg, task, num_envs), seed=seed,
                          collision_distance=task.body_diameter + cfg.collision_margin)


def training_env_fn(cfg: TrainConfig) -> Callable[[TaskConfig, int, EnvSeed], PursuitEpisode]:
    """``env_fn(task, num_envs, seed)`` of the training environments (:func:`training_env`)."""

    def env_fn(task: TaskConfig, num_envs: int, env_seed: EnvSeed) -> PursuitEpisode:
        return training_env(cfg, task, num_envs, env_seed)

    return env_fn
