"""The PettingZoo wrapper: PettingZoo's own API test, refused actions, rendering, copies' seeds and
the SuperSuit / Stable-Baselines3 recipe."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test

import mamtp_mj
from mamtp_mj.task import TaskConfig


def test_parallel_api_test_2d():
    env = mamtp_mj.parallel_env(task=TaskConfig(max_steps=60), seed=0)
    parallel_api_test(env, num_cycles=200)


def test_episode_runs_to_an_outcome_and_agents_are_named():
    env = mamtp_mj.parallel_env(task=TaskConfig(n_pursuers=2, n_evaders=1, max_steps=30), seed=1)
    obs, _ = env.reset(seed=1)
    assert env.agents == ["pursuer_0", "pursuer_1"]
    assert obs["pursuer_0"].shape == (10,)
    steps = 0
    while env.agents:
        obs, rew, term, trunc, info = env.step({a: np.array([0.3]) for a in env.agents})
        steps += 1
    assert steps <= 30
    assert info["pursuer_0"]["outcome"] in ("success", "collision", "timeout")


def test_parallel_api_test_2d_with_rates_and_their_bounds():
    task = TaskConfig(max_steps=60, observe_rates=True)
    env = mamtp_mj.parallel_env(task=task, seed=0)
    parallel_api_test(env, num_cycles=200)
    space = env.observation_space("pursuer_0")
    assert space.shape == (14,)
    np.testing.assert_allclose(space.high[-2:], [10.0, 2.0], rtol=1e-6)  # pi / w_max, 1 + 1.0
    np.testing.assert_array_equal(space.high[:12], 2.0)


def _live_env(**kwargs):
    env = mamtp_mj.parallel_env(task=TaskConfig(max_steps=40), seed=0, **kwargs)
    env.reset(seed=0)
    return env


def test_a_missing_action_is_refused_naming_the_agent_and_the_expected_ones():
    env = _live_env()
    with pytest.raises(ValueError, match=r"no action for agents \['pursuer_1'\]; expected one for each "
                                         r"of \['pursuer_0', 'pursuer_1', 'pursuer_2'\]"):
        env.step({"pursuer_0": np.array([0.1]), "pursuer_2": np.array([0.1])})
    with pytest.raises(ValueError, match="no action for agents"):
        env.step({})


def test_unknown_agents_and_ill_shaped_actions_are_refused():
    env = _live_env()
    acts = {a: np.array([0.1]) for a in env.agents}
    with pytest.raises(ValueError, match=r"unknown agents \['evader_0'\]"):
        env.step({**acts, "evader_0": np.array([0.0])})
    with pytest.raises(ValueError, match="one value"):
        env.step({**acts, "pursuer_0": np.array([0.1, 0.2])})
    env.step(acts)  # the refusals left the episode as it was: it goes on
    assert env.agents == env.possible_agents


@pytest.mark.parametrize(("action", "shown"), [
    (None, "is None"),
    (0.3, "has shape ()"),
    (np.float32(0.3), "has shape ()"),
    (np.array([[0.3]]), r"has shape \(1, 1\)"),
    (np.zeros(0), r"has shape \(0,\)"),
    ([0.1, 0.2], r"has shape \(2,\)"),
    ("fast", "is not a number"),
    ({"turn": 0.1}, "is not a number"),
])
def test_a_none_or_ill_shaped_action_is_one_line_naming_the_agent_and_the_shape(action, shown):
    env = _live_env()
    acts = {a: np.array([0.1]) for a in env.agents}
    with pytest.raises(ValueError, match=f"the action of pursuer_1 {shown}") as info:
        env.step({**acts, "pursuer_1": action})
    assert "\n" not in str(info.value) and "NaN" not in str(info.value)
    assert "shape (1,) is expected" in str(info.value)
    env.step(acts)  # nothing moved: the episode goes on
    assert env.agents == env.possible_agents


@pytest.mark.parametrize("action", [np.array([0.3]), [0.3], (0.3,), np.array([0.3], np.float32)])
def test_an_action_of_shape_one_is_taken_whatever_its_container(action):
    one, other = _live_env(), _live_env()
    a = one.step({**{k: np.array([0.1]) for k in one.agents}, "pursuer_1": action})
    same = np.array(action, dtype=np.float64)  # the value itself, at double precision
    b = other.step({**{k: np.array([0.1]) for k in other.agents}, "pursuer_1": same})
    for x, y in zip(a[0].values(), b[0].values(), strict=True):
        np.testing.assert_array_equal(x, y)


def test_a_task_may_be_a_preset_name_or_a_task_file(tmp_path):
    from mamtp_mj.task import load_task

    env = mamtp_mj.parallel_env(task="6v6_repulsive_v0.8_policy3", seed=0)
    assert env.task == load_task("6v6_repulsive_v0.8_policy3") and len(env.possible_agents) == 6
    path = tmp_path / "t.toml"
    path.write_text("n_pursuers = 2\nn_evaders = 2\n")
    assert mamtp_mj.parallel_env(task=path).task == TaskConfig(n_pursuers=2, n_evaders=2)
    assert mamtp_mj.parallel_env(task=str(path)).task.n_pursuers == 2


@pytest.mark.parametrize(("task", "needle"), [
    ("nope", "task file 'nope' does not exist (and is not a preset name"),
    (3, "task=3 is not allowed: a TaskConfig, a task TOML file or a preset name"),
    ({"n_pursuers": 2}, "is not allowed: a TaskConfig"),
])
def test_an_unknown_task_is_one_line(task, needle):
    with pytest.raises(ValueError) as info:
        mamtp_mj.parallel_env(task=task)
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_step_before_reset_or_after_the_end_is_refused():
    env = mamtp_mj.parallel_env(task=TaskConfig(max_steps=2), seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        env.step({a: np.array([0.0]) for a in env.possible_agents})
    env.reset()
    for _ in range(2):
        env.step({a: np.array([0.0]) for a in env.agents})
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def _assert_picture(frame, shape=(480, 640, 3)):
    assert isinstance(frame, np.ndarray) and frame.dtype == np.uint8 and frame.shape == shape
    assert frame.std() > 5.0  # not blank


def test_rgb_array_render_2d_gives_frames_that_follow_the_episode():
    env = _live_env(render_mode="rgb_array")
    assert "rgb_array" in env.metadata["render_modes"] and env.metadata["render_fps"] == 10
    first = env.render()
    _assert_picture(first)
    for _ in range(5):
        env.step({a: np.array([0.5]) for a in env.agents})
    later = env.render()
    _assert_picture(later)
    assert not np.array_equal(first, later)
    small = mamtp_mj.parallel_env(task=TaskConfig(max_steps=40), render_mode="rgb_array",
                                  render_size=(320, 240))
    small.reset(seed=0)
    _assert_picture(small.render(), (240, 320, 3))
    env.close()
    small.close()


@pytest.mark.slow
def test_rgb_array_render_3d_uses_the_mujoco_renderer():
    from mamtp_mj.evaluation.render import check_gl

    check_gl()
    env = mamtp_mj.parallel_env(task=TaskConfig(max_steps=40), seed=0, sim="3d", sensors="ideal",
                                render_mode="rgb_array", render_size=(320, 240))
    env.reset(seed=0)
    first = env.render()
    _assert_picture(first, (240, 320, 3))
    env.step({a: np.array([0.5]) for a in env.agents})
    _assert_picture(env.render(), (240, 320, 3))
    env.close()


def test_render_without_a_mode_warns_and_gives_none_and_unknown_modes_are_refused():
    env = _live_env()
    assert env.render_mode is None
    with pytest.warns(UserWarning, match="render mode"):
        assert env.render() is None
    with pytest.raises(ValueError, match="render_mode='human' is not allowed"):
        mamtp_mj.parallel_env(render_mode="human")
    with pytest.raises(ValueError, match="sim='2D' is not allowed"):
        mamtp_mj.parallel_env(sim="2D")


def test_parallel_api_test_with_rgb_array_rendering():
    env = mamtp_mj.parallel_env(task=TaskConfig(max_steps=30), seed=0, render_mode="rgb_array")
    parallel_api_test(env, num_cycles=50)
    _assert_picture(env.render())


def _first_obs(env) -> np.ndarray:
    obs, _ = env.reset()
    return np.stack([obs[a] for a in env.possible_agents])


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_copies_draw_their_own_episodes_and_seeds_still_repeat(how):
    def clone(env):
        return copy.deepcopy(env) if how == "deepcopy" else pickle.loads(pickle.dumps(env))

    unseeded = mamtp_mj.parallel_env()
    firsts = [_first_obs(clone(unseeded)) for _ in range(3)]
    assert not np.array_equal(firsts[0], firsts[1]) and not np.array_equal(firsts[1], firsts[2])
    assert not np.array_equal(firsts[0], _first_obs(unseeded))
    # the copies of a seeded environment differ from each other, and copy k always repeats
    repeat = clone(mamtp_mj.parallel_env(seed=5))
    env = mamtp_mj.parallel_env(seed=5)
    a, b = clone(env), clone(env)
    first_a = _first_obs(a)
    assert not np.array_equal(first_a, _first_obs(b))
    np.testing.assert_array_equal(first_a, _first_obs(repeat))
    assert not np.array_equal(first_a, _first_obs(env))
    # the same seed gives the same episodes, copy or not
    original = mamtp_mj.parallel_env()
    copied = clone(original)
    o1, _ = original.reset(seed=11)
    o2, _ = copied.reset(seed=11)
    for agent in original.possible_agents:
        np.testing.assert_array_equal(o1[agent], o2[agent])


def test_supersuit_copies_start_different_episodes_and_seed_plus_k_repeats():
    ss = pytest.importorskip("supersuit")

    def vec_env(seed=None):
        env = mamtp_mj.parallel_env(task=TaskConfig(), seed=seed)
        return ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 4, num_cpus=0)

    for seed in (None, 3):
        obs, _ = vec_env(seed).reset()
        per_copy = obs.reshape(4, 3, -1)
        for i in range(4):
            for j in range(i):
                assert not np.array_equal(per_copy[i], per_copy[j]), (seed, i, j)
    obs, _ = vec_env().reset(seed=7)  # copy k is reset with seed 7 + k
    single = mamtp_mj.parallel_env()
    for k in range(4):
        first, _ = single.reset(seed=7 + k)
        np.testing.assert_array_equal(obs.reshape(4, 3, -1)[k], np.stack(list(first.values())))


def test_the_supersuit_stable_baselines3_recipe_builds():
    ss = pytest.importorskip("supersuit")
    pytest.importorskip("stable_baselines3")
    env = mamtp_mj.parallel_env(task=TaskConfig(max_steps=20))
    assert env.render_mode is None
    vec = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(env), 2, num_cpus=0,
                                base_class="stable_baselines3")
    obs = vec.reset()
    assert obs.shape == (6, 12)
    obs, rew, done, infos = vec.step(np.zeros((6, 1), dtype=np.float32))
    assert obs.shape == (6, 12) and rew.shape == (6,) and not done.any()
