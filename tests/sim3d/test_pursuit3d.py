"""Pursuit3D: the task flown in MuJoCo with the 2D model's contract and rules."""

from __future__ import annotations

import inspect

import mujoco
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mamtp_mj
from mamtp_mj.episode import Dynamics, PursuitEpisode
from mamtp_mj.evaluation.episodes import episode_seed
from mamtp_mj.evaluation.eval3d import evaluate_3d
from mamtp_mj.evaluation.parity import random_command_parity
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.rules.events import Outcome
from mamtp_mj.sim2d.pursuit2d import Pursuit2D
from mamtp_mj.sim3d.pursuit3d import Pursuit3D, SimConfig
from mamtp_mj.sim3d.quadrotors import Quadrotors
from mamtp_mj.sim3d.scene import CAPTURED_RGB
from mamtp_mj.task import TaskConfig


@pytest.fixture(scope="module")
def env3d() -> Pursuit3D:
    return Pursuit3D(TaskConfig(relative_speed=0.8), sensors="ideal", visual=True)  # greyed evaders


def test_the_quadrotors_are_a_dynamics_of_the_one_episode(env3d):
    """Pursuit3D is the task's episode driving the MuJoCo quadrotors, not a 2D subclass."""
    quads = env3d.dynamics
    assert isinstance(quads, Quadrotors) and isinstance(quads, Dynamics)
    for name in ("reset", "advance", "perceived", "perceived_before", "step_info"):
        assert (list(inspect.signature(getattr(quads, name)).parameters)
                == list(inspect.signature(getattr(Dynamics, name)).parameters)[1:]), name
    assert isinstance(env3d, PursuitEpisode) and not isinstance(env3d, Pursuit2D)
    assert Pursuit3D.__mro__[1] is PursuitEpisode
    assert env3d.data is quads.data and env3d.navigator is quads.navigator


@pytest.mark.parametrize("episode", [0, 1, 2])
def test_same_seed_same_initial_state_in_2d_and_3d(env3d, episode):
    seed = [episode_seed(4, episode)]
    two = Pursuit2D(env3d.task, num_envs=1, auto_reset=False)
    obs2 = two.reset(seed=seed)
    obs3 = env3d.reset(seed=seed)
    np.testing.assert_array_equal(env3d.p_pos, two.p_pos)
    np.testing.assert_array_equal(env3d.p_head, two.p_head)
    np.testing.assert_array_equal(env3d.e_pos, two.e_pos)
    state = env3d.true_state()
    np.testing.assert_allclose(state[:3, :2], two.p_pos[0], atol=1e-12)
    np.testing.assert_allclose(state[:, 2], env3d.task.altitude, atol=1e-12)
    np.testing.assert_allclose(obs3, obs2, atol=1e-6)  # ideal sensors: the estimate is the truth


@pytest.mark.slow
def test_scripted_pursuit_flies_like_2d(env3d):
    task = env3d.task
    policy = pure_pursuit_policy(task)
    for episode in range(2):
        two = Pursuit2D(task, num_envs=1, auto_reset=False)
        obs2 = two.reset(seed=[episode_seed(0, episode)])
        while two.active[0]:
            obs2, *_ = two.step(policy(obs2))
        obs = env3d.reset(seed=[episode_seed(0, episode)])
        alt = []
        while env3d.active[0]:
            obs, _, term, _, info = env3d.step(policy(obs))
            alt.append(info["altitude_error"])
        assert info["outcome"][0] == Outcome.SUCCESS
        assert abs(int(env3d.steps[0]) - int(two.steps[0])) <= 0.2 * two.steps[0]
        assert max(alt) < 0.05
        for quad in env3d.scene.quads[task.n_pursuers:]:  # captured evaders are greyed
            rgba = env3d.model.geom_rgba[quad.colour_geom_ids[0]]
            np.testing.assert_allclose(rgba[:3], CAPTURED_RGB, atol=1e-6)


def test_a_flip_is_a_crash_reported_not_raised():
    env = Pursuit3D(TaskConfig(), sensors="rtk")
    env.reset(seed=[1])
    qadr = env.scene.qpos_idx[1]
    env.data.qpos[qadr[3:7]] = [0.0, 1.0, 0.0, 0.0]  # upside down
    mujoco.mj_forward(env.model, env.data)
    _, _, terminated, _, info = env.step(np.zeros(3))
    assert terminated[0] and info["outcome"][0] == Outcome.CRASH


def test_non_finite_state_is_a_crash():
    env = Pursuit3D(TaskConfig(), sensors="ideal")
    env.reset(seed=[2])
    env.data.qvel[env.scene.qvel_idx[0][0]] = np.nan
    with np.errstate(all="ignore"):
        _, _, terminated, _, info = env.step(np.zeros(3))
    assert terminated[0] and info["outcome"][0] == Outcome.CRASH
    assert np.all(np.isfinite(env.p_pos)) and np.all(np.isfinite(env.e_pos))


def test_mujoco_contact_between_pursuers_is_detected_and_evaders_are_intangible(env3d):
    env3d.reset(seed=[3])
    n = env3d.n
    q = env3d.scene.qpos_idx
    env3d.data.qpos[q[1][:3]] = env3d.data.qpos[q[0][:3]] + [0.15, 0.0, 0.0]
    mujoco.mj_forward(env3d.model, env3d.data)
    assert env3d._pursuer_contact()
    env3d.reset(seed=[3])
    env3d.data.qpos[q[n][:3]] = env3d.data.qpos[q[0][:3]] + [0.1, 0.0, 0.0]  # an evader
    mujoco.mj_forward(env3d.model, env3d.data)
    assert not env3d._pursuer_contact()


def test_evaluate_3d_reports_the_2d_keys_and_3d_errors():
    task = TaskConfig(relative_speed=0.8, max_steps=15)
    out = evaluate_3d(task, pure_pursuit_policy(task), episodes=2, seed=0, sensors="rtk")
    for key in ("episodes", "success_rate", "mean_steps_success", "collision_rate",
                "timeout_rate", "per_pursuer_return", "crash_rate", "mean_altitude_error",
                "mean_tracking_error", "safety", "safety_engaged_rate"):
        assert key in out
    assert out["timeout_rate"] == 1.0 and 0 <= out["mean_altitude_error"] < 0.05


@pytest.mark.parametrize("rates", [False, True])
def test_parallel_api_test_3d(rates):
    task = TaskConfig(max_steps=8, observe_rates=rates)
    env = mamtp_mj.parallel_env(task=task, seed=0, sim="3d", sensors="rtk" if rates else "ideal")
    parallel_api_test(env, num_cycles=20)


def test_bad_sim_settings_are_refused():
    with pytest.raises(ValueError, match="sensors='lidar'"):
        Pursuit3D(TaskConfig(), sensors="lidar")
    with pytest.raises(ValueError, match="whole number of physics steps"):
        Pursuit3D(TaskConfig(), sim=SimConfig(physics_timestep=0.003))
    with pytest.raises(ValueError, match="control_every"):
        SimConfig(control_every=0)
    for name in ("turn_ff_tau", "evader_ff_tau", "apf_lead"):
        with pytest.raises(ValueError, match=name):
            SimConfig(**{name: -0.1})


@pytest.mark.slow
@pytest.mark.parametrize("seed", [1, 2])
def test_random_commands_fly_the_2d_path_and_stay_in_the_arena(seed):
    """60 s of random heading-rate commands (a new one every 0.1 s), rtk sensors, through the
    whole Pursuit3D chain (APF off): the quad follows the 2D model's path and never leaves the
    arena although the walk slides along the border most of the time. The spec's 0.10 m RMS is
    the open-space figure of the controller alone (test_controller_flight: 0.061 m); here the
    quad must also brake at the border the 2D model stops at and then catch up with a speed
    capped by the envelope (measured 0.108 to 0.129 m, docs/controller.md)."""
    out = random_command_parity(seed=seed, seconds=60.0, sensors="rtk", apf=False)
    assert out["steps"] == 600
    assert out["border_fraction"] > 0.05  # the 2D walk slid along the border
    assert out["parity_rms_m"] <= 0.15
    assert out["max_radius_m"] < TaskConfig().arena_radius


@pytest.mark.slow
def test_parallel_workers_give_the_same_episodes():
    task = TaskConfig(relative_speed=0.8, max_steps=20)
    policy = pure_pursuit_policy(task)
    one = evaluate_3d(task, policy, episodes=3, seed=5, sensors="rtk", workers=1)
    two = evaluate_3d(task, policy, episodes=3, seed=5, sensors="rtk", workers=2)
    assert one == two


@pytest.mark.slow
def test_evaders_turn_with_feed_forward_and_track_their_path_closer():
    # an evader's velocity command turns at every step; the centripetal feed-forward of that
    # turn (evader_ff_tau = 0) keeps its quad near its path, a low-pass of 1000 s removes it
    from mamtp_mj.evaluation.scripted import pure_pursuit_policy

    task = TaskConfig()
    policy = pure_pursuit_policy(task)
    mean_error = {}
    for tau in (0.0, 1e3):
        env = Pursuit3D(task, seed=[5], sensors="ideal", sim=SimConfig(evader_ff_tau=tau))
        obs = env.reset()
        errors = []
        for _ in range(120):
            obs, *_ = env.step(policy(obs))
            if not env.active[0]:
                break
            alive = env.e_alive[0]
            gap = env.true_state()[task.n_pursuers:, :2] - env.controller.reference[task.n_pursuers:]
            errors.append(np.linalg.norm(gap, axis=1)[alive].mean())
        mean_error[tau] = float(np.mean(errors))
    assert mean_error[0.0] < 0.75 * mean_error[1e3]


@pytest.mark.slow
def test_observed_rates_in_3d_come_from_the_estimate_and_its_velocity():
    """observe_rates in MuJoCo: the rates are target_rates of the estimated positions now and
    extrapolated one step back along the estimated velocities; with ideal sensors they follow
    the 2D model's closely over the first steps of the same episode (the quads lag a little)."""
    from mamtp_mj.evaluation.scripted import proportional_navigation_policy
    from mamtp_mj.rules.events import target_rates

    task = TaskConfig(observe_rates=True)
    policy = proportional_navigation_policy(task)
    env = Pursuit3D(task, sensors="rtk")
    obs = env.reset(seed=[episode_seed(0, 1)])
    assert obs.shape == (1, 3, task.obs_dim)
    np.testing.assert_array_equal(obs[..., -2:], 0.0)
    for _ in range(5):
        obs, *_ = env.step(policy(obs))
        state = env.navigator.state
        est, vel = state[None, :, :2], state[None, :, 7:9]
        back = est - task.dt * vel
        expect = target_rates(task, est[:, :3], est[:, 3:], back[:, :3], back[:, 3:],
                              env.assignment)
        np.testing.assert_allclose(obs[..., -2:], expect, rtol=1e-5, atol=1e-5)
    ideal, two = Pursuit3D(task, sensors="ideal"), Pursuit2D(task, 1, auto_reset=False)
    o3, o2 = ideal.reset(seed=[episode_seed(0, 1)]), two.reset(seed=[episode_seed(0, 1)])
    gaps = []
    for _ in range(20):
        act = policy(o2)
        o3, *_ = ideal.step(act)
        o2, *_ = two.step(act)
        gaps.append(np.abs(o3[0, :, -2:] - o2[0, :, -2:]))
    # measured: median gaps 0.01 (LOS rate) and 0.05 (range rate, of 2); the APF's turns at the
    # start, which the 2D model makes at once and the quads over a few steps, give the largest
    median = np.median(np.array(gaps), axis=(0, 1))
    assert median[0] < 0.03 and median[1] < 0.1, median
