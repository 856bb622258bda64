"""Pursuit3D over B environments at once: the same episodes as B single runs (docs/pursuit3d.md)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.evaluation.episodes import episode_seed
from mamtp_mj.evaluation.eval3d import evaluate_3d, run_episodes_3d_ids
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.sim3d.pursuit3d import Pursuit3D
from mamtp_mj.sim3d.quadrotors import Quadrotors
from mamtp_mj.task import TaskConfig

TASK = TaskConfig(relative_speed=0.8, max_steps=25)


def _single(seed: int, actions: list[np.ndarray]) -> dict:
    env = Pursuit3D(TASK, seed=[seed], sensors="rtk")
    obs = [env.reset()]
    states, outcomes = [env.true_state()], []
    for a in actions:
        if not env.active[0]:
            break
        o, _, _, _, info = env.step(a[None])
        obs.append(o)
        states.append(env.true_state())
        outcomes.append(int(info["outcome"][0]))
    return {"obs": obs, "states": states, "outcomes": outcomes, "steps": int(env.steps[0])}


@pytest.mark.slow
def test_batched_environments_fly_the_single_runs():
    """Four arenas stepped together, each with its own random actions, give each single
    run's observations and true states (to float tolerance), outcomes and step counts exactly."""
    seeds = [episode_seed(3, e) for e in range(4)]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (20, 4, TASK.n_pursuers))
    env = Pursuit3D(TASK, seed=seeds, sensors="rtk", num_envs=4)
    obs = [env.reset()]
    states, outcomes, steps = [env.true_states()], [], []
    for t in range(20):
        o, _, _, _, info = env.step(actions[t])
        obs.append(o)
        states.append(env.true_states())
        outcomes.append(info["outcome"].copy())
        steps.append(env.steps.copy())
    for b, s in enumerate(seeds):
        one = _single(s, [actions[t, b] for t in range(20)])
        k = len(one["states"])
        for t in range(k):
            np.testing.assert_allclose(obs[t][b], one["obs"][t][0], rtol=0, atol=1e-9)
            np.testing.assert_allclose(states[t][b], one["states"][t], rtol=0, atol=1e-9)
        assert [int(outcomes[t][b]) for t in range(k - 1)] == one["outcomes"]
        assert int(steps[k - 2][b]) == one["steps"]


def test_reset_envs_restarts_one_arena_as_a_fresh_single_run():
    """An arena restarted mid-batch (``reset_envs``) flies the episode of a fresh single run
    seeded the same, although its neighbour is 5 steps into its own episode."""
    policy = pure_pursuit_policy(TASK)
    env = Pursuit3D(TASK, seed=[11, 12], sensors="rtk", num_envs=2)
    obs = env.reset()
    for _ in range(5):
        obs, *_ = env.step(np.concatenate([policy(obs[k:k + 1]) for k in range(2)]))
    obs = env.reset_envs([1], [99])
    single = Pursuit3D(TASK, seed=[99], sensors="rtk")
    obs1 = single.reset()
    np.testing.assert_array_equal(obs[1], obs1[0])
    for _ in range(8):
        obs, *_ = env.step(np.concatenate([policy(obs[k:k + 1]) for k in range(2)]))
        obs1, *_ = single.step(policy(obs1))
        np.testing.assert_allclose(env.true_states()[1], single.true_state(), rtol=0, atol=1e-9)
        np.testing.assert_allclose(obs[1], obs1[0], rtol=0, atol=1e-6)


@pytest.mark.slow
def test_arenas_reset_together_again_after_one_restarted_alone():
    """Arenas on different schedules (one restarted alone) and then reset together (one
    schedule again, the sensors' and filter's fast path) fly the single runs seeded alike."""
    policy = pure_pursuit_policy(TASK)
    env = Pursuit3D(TASK, seed=[21, 22], sensors="rtk", num_envs=2)
    obs = env.reset()
    obs, *_ = env.step(np.concatenate([policy(obs[k:k + 1]) for k in range(2)]))
    env.reset_envs([0], [23])
    assert not env.navigator.estimator._sync
    obs = env.reset(seed=[31, 32])
    assert env.navigator.estimator._sync and env.navigator.suite._sync
    singles = [Pursuit3D(TASK, seed=[s], sensors="rtk") for s in (31, 32)]
    obs1 = [one.reset() for one in singles]
    for _ in range(6):
        obs, *_ = env.step(np.concatenate([policy(obs[k:k + 1]) for k in range(2)]))
        for k, one in enumerate(singles):
            obs1[k], *_ = one.step(policy(obs1[k]))
            np.testing.assert_allclose(env.true_states()[k], one.true_state(), rtol=0, atol=1e-9)
            np.testing.assert_allclose(obs[k], obs1[k][0], rtol=0, atol=1e-6)


def test_auto_reset_restarts_ended_arenas_and_keeps_the_last_observation():
    task = TaskConfig(relative_speed=0.8, max_steps=3)
    env = Pursuit3D(task, seed=[1, 2], sensors="ideal", num_envs=2, auto_reset=True)
    obs = env.reset()
    for _ in range(3):
        obs, _, _, truncated, info = env.step(np.zeros((2, task.n_pursuers)))
    assert truncated.all() and env.active.all() and (env.steps == 0).all()
    assert not np.array_equal(info["final_obs"], obs)


def test_frame_hook_needs_one_environment():
    with pytest.raises(ValueError, match="frame_hook needs num_envs=1"):
        Pursuit3D(TASK, num_envs=2, frame_hook=lambda env: None)


@pytest.mark.slow
def test_records_do_not_depend_on_batch_size_or_workers():
    task = TaskConfig(relative_speed=0.8, max_steps=30)
    policy = pure_pursuit_policy(task)
    ids = list(range(5))
    one = run_episodes_3d_ids(task, policy, ids, seed=2, sensors="rtk", batch=1)
    four = run_episodes_3d_ids(task, policy, ids, seed=2, sensors="rtk", batch=4)
    assert one == four
    summaries = [evaluate_3d(task, policy, episodes=5, seed=2, sensors="rtk", workers=w, batch=b)
                 for w in (1, 2) for b in (1, 4)]
    assert all(s == summaries[0] for s in summaries)


def test_physics_threads_fly_the_same_episodes_bit_for_bit():
    """The arenas' physics steps shared by 1, 2 or 3 threads (more than the arenas of a batch
    at the end): the same records, and the same true states after every policy step."""
    task = TaskConfig(relative_speed=0.8, max_steps=12)
    policy = pure_pursuit_policy(task)
    ids = list(range(5))
    records = [run_episodes_3d_ids(task, policy, ids, seed=4, batch=b, threads=t)
               for b, t in ((4, 1), (4, 2), (2, 3))]
    assert records[1] == records[0] and records[2] == records[0]
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, (8, 3, task.n_pursuers))
    runs = []
    for threads in (1, 2):
        env = Pursuit3D(task, seed=[7, 8, 9], num_envs=3, threads=threads)
        env.reset()
        runs.append([env.step(a)[0].copy() for a in actions] + [env.true_states()])
        env.close()
    for one, two in zip(*runs, strict=True):
        assert np.array_equal(one, two)


def test_threads_must_be_a_positive_int():
    with pytest.raises(ValueError, match="threads=0 is not allowed"):
        Pursuit3D(TASK, threads=0)
    with pytest.raises(ValueError, match="threads=0 is not allowed"):
        evaluate_3d(TASK, pure_pursuit_policy(TASK), episodes=1, threads=0)


def test_a_long_evaluation_prints_its_estimate_first(monkeypatch, capsys):
    """Above ESTIMATE_ABOVE_S of modelled time, with progress on, one line names the episodes,
    the team and the processes before the first episode; without progress nothing."""
    import mamtp_mj.evaluation.eval3d as eval3d

    task = TaskConfig(relative_speed=0.8, max_steps=3)
    monkeypatch.setattr(eval3d, "ESTIMATE_ABOVE_S", 0.0)
    eval3d.evaluate_3d(task, pure_pursuit_policy(task), episodes=2, workers=1, progress=False)
    assert "about" not in capsys.readouterr().err
    eval3d.evaluate_3d(task, pure_pursuit_policy(task), episodes=2, workers=1, progress=True)
    first = capsys.readouterr().err.splitlines()[0]
    assert first.startswith("eval 3d: 2 episodes of 3 v 3 on 1 process, about ")


def test_the_estimate_model_is_the_measured_rates_and_a_power_law_between():
    from mamtp_mj.evaluation import eval3d

    assert eval3d.episodes_per_s(3) == pytest.approx(eval3d.EPISODES_PER_S_3V3)
    assert eval3d.episodes_per_s(9) == pytest.approx(eval3d.EPISODES_PER_S_9V9)
    assert eval3d.episodes_per_s(9) < eval3d.episodes_per_s(6) < eval3d.episodes_per_s(3)
    task = TaskConfig()
    assert eval3d.estimate_s(task, 36, 2) == pytest.approx(36 / eval3d.EPISODES_PER_S_3V3 / 2)
    # a 0.5 s policy step (the literal scale, 2 Hz) flies five times the physics of 0.1 s
    slow = TaskConfig(dt=0.5)
    assert eval3d.estimate_s(slow, 36, 2) == pytest.approx(5 * eval3d.estimate_s(task, 36, 2))


@given(st.integers(1, 40), st.integers(1, 12), st.integers(0, 2**31))
@settings(max_examples=60, deadline=None)
def test_the_step_errors_of_a_batch_are_each_environments_own(b, n, seed):
    """Quadrotors._record_errors over B environments at once gives each active environment
    what the mean over its own pursuers gives, bit for bit; the others keep theirs."""
    rng = np.random.default_rng(seed)
    z = rng.normal(1.0, 0.3, (b, n)) * np.exp(rng.normal(0, 2, (b, n)))
    p1, goal = rng.normal(0, 3, (b, n, 2)), rng.normal(0, 3, (b, n, 2))
    active = rng.random(b) < 0.7
    quads = SimpleNamespace(task=TaskConfig(), alt_err=np.full(b, -1.0), track_err=np.full(b, -1.0))
    Quadrotors._record_errors(quads, active, z, p1, goal)
    for e in range(b):
        alt = float(np.mean(np.abs(z[e] - quads.task.altitude))) if active[e] else -1.0
        track = float(np.mean(np.linalg.norm(p1[e] - goal[e], axis=-1))) if active[e] else -1.0
        assert quads.alt_err[e] == alt and quads.track_err[e] == track
