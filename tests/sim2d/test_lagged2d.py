"""The training aids of the 2D model: a first-order velocity lag and a wider collision distance."""

from __future__ import annotations

import inspect
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.training.config import TrainConfig
from mamtp.training.run import training_env_fn

from mamtp_mj.episode import PursuitEpisode
from mamtp_mj.rules.events import Outcome
from mamtp_mj.sim2d.lagged2d import LaggedKinematics2D, LaggedPursuit2D
from mamtp_mj.sim2d.pursuit2d import Kinematics2D, Pursuit2D
from mamtp_mj.task import TaskConfig


def _steps(env, actions):
    env.reset()
    out = []
    for a in actions:
        out.append(env.step(a))
    return out


@pytest.mark.slow
@settings(max_examples=12, deadline=None)
@given(n=st.integers(1, 4), m=st.integers(1, 4), seed=st.integers(0, 2**31),
       path=st.sampled_from(["circle", "concentric", "repulsive"]))
def test_without_lag_it_is_the_papers_model(n, m, seed, path):
    task = TaskConfig(n_pursuers=n, n_evaders=m, evader_path=path, max_steps=60)
    actions = np.random.default_rng(seed).uniform(-1, 1, size=(80, 2, n))
    plain = Pursuit2D(task, num_envs=2, seed=seed)
    lagged = LaggedPursuit2D(task, num_envs=2, seed=seed, velocity_lag=0.0)
    for a in actions:
        if not plain._ready:
            plain.reset()
            lagged.reset()
        o1, r1, te1, tr1, i1 = plain.step(a)
        o2, r2, te2, tr2, i2 = lagged.step(a)
        np.testing.assert_allclose(lagged.p_pos, plain.p_pos, atol=1e-9)
        np.testing.assert_allclose(lagged.e_pos, plain.e_pos, atol=1e-9)
        np.testing.assert_array_equal(i1["outcome"], i2["outcome"])


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31), lag=st.floats(0.05, 1.0))
def test_a_lagged_agent_is_never_faster_than_its_command(seed, lag):
    # the velocity is a convex combination of commands of norm v_p (v_e): never longer
    task = TaskConfig(n_pursuers=3, n_evaders=3, max_steps=80)
    env = LaggedPursuit2D(task, num_envs=3, seed=seed, velocity_lag=lag)
    env.reset()
    rng = np.random.default_rng(seed)
    for _ in range(120):
        env.step(rng.uniform(-1, 1, size=(3, 3)))
        assert np.all(np.linalg.norm(env.p_vel, axis=-1) <= task.pursuer_speed * (1 + 1e-9))
        assert np.all(np.linalg.norm(env.e_vel, axis=-1) <= task.evader_speed * (1 + 1e-9))


def test_velocity_approaches_a_constant_command_exponentially():
    # one pursuer, no APF, heading held: the command is v_p along x. From rest the step-k
    # displacement is v_p dt (1 - (1 - g)^k), g = 1 - exp(-dt / tau) (hand-derived)
    task = TaskConfig(n_pursuers=1, n_evaders=1, apf=False, evader_path="circle",
                      relative_speed=0.1, capture_radius=0.01)
    tau = 0.3
    env = LaggedPursuit2D(task, num_envs=1, seed=0, auto_reset=False, velocity_lag=tau)
    env.reset()
    env.p_pos[0, 0] = [0.0, 0.0]
    env.p_head[0, 0] = 0.0
    env.step(np.zeros((1, 1)))  # the first step flies the command at once (flying start)
    np.testing.assert_allclose(env.p_vel[0, 0], [task.pursuer_speed, 0.0], atol=1e-12)
    env.p_vel[:] = 0.0  # from rest
    g = 1.0 - math.exp(-task.dt / tau)
    for k in range(1, 6):
        x0 = env.p_pos[0, 0, 0]
        env.step(np.zeros((1, 1)))
        expected = task.pursuer_speed * task.dt * (1.0 - (1.0 - g) ** k)
        assert env.p_pos[0, 0, 0] - x0 == pytest.approx(expected, rel=1e-12)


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
    with pytest.raises(ValueError, match="velocity_lag"):
        LaggedPursuit2D(task, velocity_lag=-0.1)


def test_the_simulators_take_no_training_aid():
    # the training aids enter through the training environment (mamtp.training.environment)
    task = TaskConfig()
    for cls in (Pursuit2D, LaggedPursuit2D):
        assert "collision_distance" not in inspect.signature(cls).parameters
        assert cls(task, num_envs=1, seed=0).collision_distance == task.body_diameter


def test_training_picks_its_environments_from_the_config():
    task = TaskConfig()
    plain = training_env_fn(TrainConfig())(task, 2, 0)
    assert type(plain.dynamics) is Kinematics2D and plain.collision_distance == task.body_diameter
    assert plain.auto_reset and plain.num_envs == 2
    env = training_env_fn(TrainConfig(velocity_lag=0.2, collision_margin=0.15))(task, 2, 0)
    assert isinstance(env.dynamics, LaggedKinematics2D) and env.dynamics.velocity_lag == 0.2
    assert env.collision_distance == pytest.approx(task.body_diameter + 0.15)
    lead = training_env_fn(TrainConfig(apf_lead=0.1))(task, 2, 0)
    assert isinstance(lead.dynamics, LaggedKinematics2D) and lead.dynamics.velocity_lag == 0.0
    for bad in ({"velocity_lag": -0.2}, {"collision_margin": -0.01}):
        with pytest.raises(ValueError, match=next(iter(bad))):
            TrainConfig(**bad)


@pytest.mark.parametrize("cfg", [TrainConfig(), TrainConfig(collision_margin=0.15),
                                 TrainConfig(velocity_lag=0.2, apf_lead=0.1)])
def test_the_training_environment_is_the_simulator_with_its_aids(cfg):
    """The training environment steps exactly as the public simulator of its dynamics, but for
    the collision distance, judged with the margin."""
    task = TaskConfig(n_pursuers=4, n_evaders=3, max_steps=40)
    train = training_env_fn(cfg)(task, 3, 4)
    lagged = cfg.velocity_lag > 0 or cfg.apf_lead > 0
    sim = (LaggedPursuit2D(task, 3, seed=4, velocity_lag=cfg.velocity_lag, apf_lead=cfg.apf_lead)
           if lagged else Pursuit2D(task, 3, seed=4))
    sim.collision_distance = train.collision_distance
    np.testing.assert_array_equal(train.reset(), sim.reset())
    rng = np.random.default_rng(1)
    for _ in range(60):
        a = rng.uniform(-1, 1, (3, 4))
        out_t, out_s = train.step(a), sim.step(a)
        for x, y in zip(out_t[:4], out_s[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(out_t[4]["outcome"], out_s[4]["outcome"])


def test_apf_lead_repels_closing_pursuers_earlier():
    # two pursuers 1.0 m apart flying head-on at v_p (no target): beyond D_cz they feel nothing,
    # but 0.3 s ahead they are 1.0 - 2 * 0.3 * 1.16 = 0.304 m apart: both turn away at once
    task = TaskConfig(n_pursuers=2, n_evaders=1, evader_path="circle", relative_speed=0.1)
    moved = {}
    for lead in (0.0, 0.3):
        env = LaggedPursuit2D(task, num_envs=1, seed=0, auto_reset=False, velocity_lag=1e-9,
                              apf_lead=lead)
        env.reset()
        env.p_pos[0] = [[-0.5, 0.0], [0.5, 0.0]]
        env.p_head[0] = [0.0, np.pi]
        env.p_vel[0] = [[task.pursuer_speed, 0.0], [-task.pursuer_speed, 0.0]]
        env.e_alive[0] = False  # no target term
        env._fresh[0] = False
        env.step(np.zeros((1, 2)))
        moved[lead] = env.p_pos[0].copy()
    np.testing.assert_allclose(moved[0.0][:, 1], 0.0, atol=1e-12)  # straight on
    assert moved[0.3][0, 0] < -0.5 + task.pursuer_speed * task.dt - 1e-3  # slowed along x
