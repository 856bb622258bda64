"""The training environment (mamtp.training.environment): the paper's 2D kinematics with the
training aid of a wider collision distance, which the simulators themselves do not take."""

from __future__ import annotations

import inspect

import numpy as np
import pytest
from mamtp.training.config import TrainConfig
from mamtp.training.run import training_env_fn

from mamtp_mj.episode import PursuitEpisode
from mamtp_mj.rules.events import Outcome
from mamtp_mj.sim2d.pursuit2d import Kinematics2D, Pursuit2D
from mamtp_mj.task import TaskConfig


def test_a_wider_collision_distance_ends_near_misses():
    task = TaskConfig(n_pursuers=2, n_evaders=1, apf=False)
    results = {}
    for distance in (None, 0.35):
        env = PursuitEpisode(task, Kinematics2D(task), seed=0, auto_reset=False,
                             collision_distance=distance)
        env.reset()
        env.p_pos[0] = [[0.0, 0.0], [0.0, 0.3]]  # 0.3 m apart, flying in parallel
        env.p_head[0] = [0.0, 0.0]
        env.e_pos[0] = [[-4.0, 0.0]]
        results[distance] = int(env.step(np.zeros((1, 2)))[4]["outcome"][0])
    assert results[None] == Outcome.RUNNING  # R_i = 0.2 m: a near miss
    assert results[0.35] == Outcome.COLLISION
    with pytest.raises(ValueError, match="collision_distance=0.1 is not allowed"):
        PursuitEpisode(task, Kinematics2D(task), collision_distance=0.1)


def test_the_simulator_takes_no_training_aid():
    # the training aids enter through the training environment (mamtp.training.environment)
    task = TaskConfig()
    assert "collision_distance" not in inspect.signature(Pursuit2D).parameters
    assert Pursuit2D(task, num_envs=1, seed=0).collision_distance == task.body_diameter


def test_training_builds_its_environments_from_the_config():
    task = TaskConfig()
    plain = training_env_fn(TrainConfig())(task, 2, 0)
    assert type(plain.dynamics) is Kinematics2D and plain.collision_distance == task.body_diameter
    assert plain.auto_reset and plain.num_envs == 2
    env = training_env_fn(TrainConfig(collision_margin=0.15))(task, 2, 0)
    assert type(env.dynamics) is Kinematics2D
    assert env.collision_distance == pytest.approx(task.body_diameter + 0.15)
    with pytest.raises(ValueError, match="collision_margin"):
        TrainConfig(collision_margin=-0.01)


@pytest.mark.parametrize("cfg", [TrainConfig(), TrainConfig(collision_margin=0.15)])
def test_the_training_environment_is_the_simulator_with_its_aids(cfg):
    """The training environment steps exactly as the public simulator, but for the collision
    distance, judged with the margin."""
    task = TaskConfig(n_pursuers=4, n_evaders=3, max_steps=40)
    train = training_env_fn(cfg)(task, 3, 4)
    sim = Pursuit2D(task, 3, seed=4)
    sim.collision_distance = train.collision_distance
    np.testing.assert_array_equal(train.reset(), sim.reset())
    rng = np.random.default_rng(1)
    for _ in range(60):
        a = rng.uniform(-1, 1, (3, 4))
        out_t, out_s = train.step(a), sim.step(a)
        for x, y in zip(out_t[:4], out_s[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(out_t[4]["outcome"], out_s[4]["outcome"])
