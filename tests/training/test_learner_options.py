"""The learner-only options of docs/training.md, "Learning that holds": critic gradient
clipping per network, the learning-rate schedule, weight averaging and the final leader."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.training.config import TrainConfig, TrainConfigError
from mamtp.training.matd3 import MATD3, set_lr_factor
from mamtp.training.networks import StackedMLP
from mamtp.training.run import open_run

from mamtp_mj.task import TaskConfig


@settings(max_examples=25, deadline=None)
@given(groups=st.integers(1, 5), max_norm=st.floats(1e-3, 10.0), seed=st.integers(0, 1000))
def test_per_group_clipping_equals_torch_clipping_each_network_alone(
        groups: int, max_norm: float, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    net = StackedMLP(groups, [4, 8, 1], generator=gen)
    x = torch.randn(groups, 16, 4, generator=gen)
    (net(x) ** 3).sum().backward()
    expected = []
    for g in range(groups):  # oracle: torch's own clip_grad_norm_ on network g alone
        grads = [p.grad[g].clone().requires_grad_(False) for p in net.parameters()]
        params = [torch.zeros_like(gr, requires_grad=True) for gr in grads]
        for p, gr in zip(params, grads, strict=True):
            p.grad = gr
        torch.nn.utils.clip_grad_norm_(params, max_norm)
        expected.append([p.grad for p in params])
    net.clip_grad_norm_per_group_(max_norm)
    for g in range(groups):
        for p, e in zip(net.parameters(), expected[g], strict=True):
            torch.testing.assert_close(p.grad[g], e, rtol=1e-5, atol=1e-7)
        norm = torch.sqrt(sum((p.grad[g] ** 2).sum() for p in net.parameters()))
        assert float(norm) <= max_norm * (1 + 1e-5)


@pytest.mark.parametrize(("field", "value"), [("critic_grad_clip", -0.1)])
def test_bad_learner_options_are_refused_in_one_line(field: str, value: float) -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(**{field: value})
    assert field in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("value", [1.0, -0.1, 1.5])
def test_average_last_outside_0_1_is_refused(value: float) -> None:
    with pytest.raises(TrainConfigError, match="average_last"):
        TrainConfig(average_last=value)


@pytest.mark.slow
def test_average_last_writes_the_mean_of_the_late_snapshots(tmp_path: Path) -> None:
    import json

    from mamtp.training.run import train

    cfg = TrainConfig(episodes=12, batch_size=32, replay_size=300, hidden=(8,), num_envs=4,
                      warmup_steps=64, updates_per_step=0.25, eval_every=4, eval_episodes=2,
                      checkpoint_every=4, algo="matd3", average_last=0.5)
    summary = train((TaskConfig(max_steps=20), cfg), tmp_path / "run", seed=0, progress=False)
    run = tmp_path / "run"
    # the last half of 12 episodes: the policies evaluated at episodes 8 and 12
    assert summary["final_eval"]["averaged_episodes"] == [8, 12]
    assert summary["last_eval"]["episode"] == 12
    assert json.loads((run / "run.json").read_text())["final_eval"]["averaged_episodes"] == [8, 12]
    snaps = [torch.load(run / "snapshots" / f"policy_ep{e:06d}.pt", weights_only=True)
             for e in (8, 12)]
    final = torch.load(run / "policy.pt", weights_only=True)
    for key, value in final["actor"].items():
        torch.testing.assert_close(value, (snaps[0]["actor"][key] + snaps[1]["actor"][key]) / 2)
    assert final["episode"] == 12 and final["leader"] == snaps[1]["leader"]
    from mamtp.training.evaluate import load_policy

    load_policy(run / "policy.pt", TaskConfig(max_steps=20))  # an ordinary policy file


@pytest.mark.parametrize(("episode", "factor"), [(0, 1.0), (4, 1.0), (5, 0.95), (50, 0.5),
                                                  (94, 0.1), (95, 0.05), (99, 0.05), (100, 0.05)])
def test_the_linear_schedule_steps_down_by_5_percent_every_20th_of_the_run(
        episode: int, factor: float) -> None:
    cfg = TrainConfig(episodes=100, lr_schedule="linear")  # a step every 5 episodes
    assert cfg.lr_factor(episode) == pytest.approx(factor)
    assert TrainConfig(episodes=100).lr_factor(episode) == 1.0  # constant: the paper


@settings(max_examples=50, deadline=None)
@given(episodes=st.integers(1, 20_000), a=st.integers(0, 20_000), b=st.integers(0, 20_000))
def test_the_linear_factor_never_rises_and_stays_in_5_percent_to_1(episodes: int, a: int,
                                                                     b: int) -> None:
    cfg = TrainConfig(episodes=episodes, lr_schedule="linear")
    lo, hi = sorted((a, b))
    assert 0.05 - 1e-12 <= cfg.lr_factor(hi) <= cfg.lr_factor(lo) <= 1.0


def test_set_lr_factor_scales_both_adams_from_the_configured_rates() -> None:
    cfg = TrainConfig(actor_lr=2e-4, critic_lr=1e-3, hidden=(8,))
    agent = MATD3(2, 6, cfg)
    for factor in (0.5, 0.05, 1.0):
        set_lr_factor(agent, factor)
        assert agent.actor_opt.param_groups[0]["lr"] == pytest.approx(2e-4 * factor)
        assert agent.critic_opt.param_groups[0]["lr"] == pytest.approx(1e-3 * factor)


def test_a_bad_lr_schedule_is_refused_in_one_line() -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(lr_schedule="cosine")
    assert "lr_schedule" in str(err.value) and "linear" in str(err.value)
    assert "\n" not in str(err.value)


def test_a_run_learns_at_the_scheduled_rate_of_its_episode(tmp_path: Path) -> None:
    from mamtp.training.run import learn

    cfg = TrainConfig(episodes=100, num_envs=2, lr_schedule="linear", actor_lr=1e-4)
    run = open_run((TaskConfig(), cfg), tmp_path / "run", 0, None, None, None, None)
    for episode, factor in ((0, 1.0), (50, 0.5), (97, 0.05)):
        run.state.episode = episode
        learn(run)
        assert run.state.agent.actor_opt.param_groups[0]["lr"] == pytest.approx(1e-4 * factor)
        assert run.state.agent.critic_opt.param_groups[0]["lr"] == pytest.approx(1e-3 * factor)




@pytest.mark.slow
@pytest.mark.parametrize("algo", ["dao-matd3", "matd3"])
def test_final_leader_evaluated_makes_the_best_actor_as_leader_the_policys(
        tmp_path: Path, algo: str) -> None:
    """A stand-in evaluation scores each actor as leader (MATD3: also every pursuer its own) by
    how much its output differs from a reference on fixed observations: the final policy's
    leader is the argmax, recomputed here."""
    import json

    import numpy as np
    from mamtp.training.evaluate import load_policy
    from mamtp.training.run import train

    from mamtp_mj.evaluation.episodes import evaluate_2d

    task = TaskConfig(max_steps=20)
    probe = np.random.default_rng(0).uniform(-1, 1, (4, 3, task.obs_dim)).astype(np.float32)

    def score(policy) -> float:  # in (0, 1), distinct per actor
        return float(1.0 / (1.0 + np.abs(policy(probe) - 0.3).sum()))

    def fake_eval(task_, policy, episodes, seed=0, **kw):
        res = evaluate_2d(task_, policy, episodes, seed=seed, **kw)
        return {**res, "success_rate": score(policy)}

    cfg = TrainConfig(episodes=12, batch_size=32, replay_size=300, hidden=(8,), num_envs=4,
                      warmup_steps=64, updates_per_step=0.25, eval_every=4, eval_episodes=2,
                      checkpoint_every=4, algo=algo, dao_epsilon=2, average_last=0.5,
                      final_leader="evaluated")
    summary = train((task, cfg), tmp_path / "run", seed=0, progress=False, evaluate_fn=fake_eval)
    from mamtp.training.checkpoint import read_policy
    from mamtp.training.evaluate import actor_policy

    actor = read_policy(tmp_path / "run" / "policy.pt").actor
    expected = [score(actor_policy(actor, m)) for m in range(3)]
    final = summary["final_eval"]
    assert final["leader_success"] == pytest.approx(expected)
    if algo == "dao-matd3":
        assert summary["leader"] == int(np.argmax(expected)) and "own_actors_success" not in final
    else:
        own = score(actor_policy(actor, None))
        assert final["own_actors_success"] == pytest.approx(own)
        assert summary["leader"] == (-1 if own >= max(expected) else int(np.argmax(expected)))
    assert torch.load(tmp_path / "run" / "policy.pt", weights_only=True)["leader"] == summary["leader"]
    assert json.loads((tmp_path / "run" / "run.json").read_text())["leader"] == summary["leader"]
    assert final["averaged_episodes"] == [8, 12]
    load_policy(tmp_path / "run" / "policy.pt", task)


def test_final_leader_episodes_needs_the_evaluated_pick() -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(algo="dao-matd3", final_leader_episodes=500)
    assert "final_leader_episodes=500" in str(err.value) and "evaluated" in str(err.value)
    with pytest.raises(TrainConfigError, match="final_leader_episodes=-1"):
        TrainConfig(algo="dao-matd3", final_leader="evaluated", final_leader_episodes=-1)


@pytest.mark.parametrize(("pick_episodes", "expected"), [(0, 2), (7, 7)])
@pytest.mark.parametrize(("algo", "scores", "leader"), [
    ("dao-matd3", [0.5, 1.0, 0.5], 1),  # DAO: each actor as leader, the best leads
    ("matd3", [0.9, 0.5, 1.0, 0.5], 1),  # MATD3: its own actors first, then each as leader
    ("matd3", [1.0, 0.5, 1.0, 0.5], None),  # a tie: the own actors (the lower index) win
])
def test_the_final_pick_scores_each_candidate_on_final_leader_episodes(
        tmp_path: Path, pick_episodes: int, expected: int, algo: str, scores: list[float],
        leader: int | None) -> None:
    """Each candidate is scored once, on final_leader_episodes episodes of eval_seed (0:
    eval_episodes), by a stand-in evaluation returning ``scores`` in order; the best wins."""
    from mamtp.training.checkpoint import policy_payload, save_atomic
    from mamtp.training.run import pick_final_leader

    cfg = TrainConfig(algo=algo, hidden=(8,), num_envs=2, eval_episodes=2, eval_seed=5,
                      final_leader="evaluated", final_leader_episodes=pick_episodes)
    run = open_run((TaskConfig(), cfg), tmp_path / "run", 0, None, None, None, None)
    path = tmp_path / "policy.pt"
    save_atomic(policy_payload(run.state.agent, cfg, run.task, 0, 0, 0, 0), path)
    calls = []

    def fake_eval(task, policy, episodes, seed=0, **kw):
        calls.append((episodes, seed))
        return {"success_rate": scores[len(calls) - 1], "mean_steps_success": 10.0}

    best, successes, own = pick_final_leader(run.task, cfg, path, fake_eval)
    assert calls == [(expected, 5)] * len(scores)
    assert best == leader
    own_expected = scores[0] if algo == "matd3" else None
    assert own == own_expected and successes == scores[len(scores) - 3:]


@pytest.mark.slow
def test_dao_leader_pick_evaluated_leads_with_the_best_actor_on_fresh_episodes(
        tmp_path: Path) -> None:
    """A stand-in evaluation scores each policy by its output on fixed observations: at every
    pick each actor is scored once as leader, on a seed of the pick's own, and the best leads
    the next episodes (the evaluation that follows records it)."""
    import csv

    import numpy as np
    from mamtp.training.run import train

    from mamtp_mj.evaluation.episodes import evaluate_2d

    task = TaskConfig(max_steps=20)
    probe = np.random.default_rng(0).uniform(-1, 1, (4, 3, task.obs_dim)).astype(np.float32)
    calls: list[tuple[int, int, float]] = []

    def fake_eval(task_, policy, episodes, seed=0, **kw):
        res = evaluate_2d(task_, policy, episodes, seed=seed, **kw)
        score = float(1.0 / (1.0 + np.abs(policy(probe) - 0.3).sum()))
        calls.append((seed, episodes, score))
        return {**res, "success_rate": score}

    # 4 episodes of 20 steps end together; the replay is full after 16 steps: a pick at
    # every evaluation from the first on
    cfg = TrainConfig(episodes=16, batch_size=32, replay_size=64, hidden=(8,), num_envs=4,
                      warmup_steps=64, updates_per_step=0.25, eval_every=2, eval_episodes=2,
                      checkpoint_every=8, algo="dao-matd3", dao_epsilon=2,
                      dao_leader_pick="evaluated")
    train((task, cfg), tmp_path / "run", seed=0, progress=False, evaluate_fn=fake_eval)
    picks = [c for c in calls if c[0] != cfg.eval_seed]
    assert picks and len(picks) % 3 == 0 and all(c[1] == cfg.eval_episodes for c in picks)
    triples = [picks[i:i + 3] for i in range(0, len(picks), 3)]
    assert all(len({c[0] for c in t}) == 1 for t in triples)  # one seed per pick ...
    assert len({t[0][0] for t in triples}) == len(triples)  # ... a new one each time
    chosen = [int(np.argmax([c[2] for c in t])) for t in triples]
    with open(tmp_path / "run" / "metrics.csv") as fh:
        leaders = [int(r["leader"]) for r in csv.DictReader(fh)]
    assert leaders == chosen and len(chosen) == 4, (leaders, chosen)


def test_dao_leader_pick_is_refused_for_matd3_in_one_line() -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(algo="matd3", dao_leader_pick="evaluated")
    assert "dao_leader_pick='evaluated'" in str(err.value) and "dao-matd3" in str(err.value)
    with pytest.raises(TrainConfigError, match="dao_leader_pick"):
        TrainConfig(algo="dao-matd3", dao_leader_pick="best")


@settings(max_examples=20, deadline=None)
@given(groups=st.integers(1, 4), seed=st.integers(0, 1000),
       hidden=st.lists(st.integers(2, 9), min_size=1, max_size=3))
def test_a_stacked_mlp_is_torchs_mlp_per_group(groups: int, seed: int, hidden: list[int]
                                                ) -> None:
    gen = torch.Generator().manual_seed(seed)
    net = StackedMLP(groups, [5, *hidden, 1], generator=gen).double()
    x = torch.randn(groups, 7, 5, generator=gen, dtype=torch.float64) * 3
    got = net(x)
    for g in range(groups):  # oracle: torch's Linear and ReLU layers
        layers: list[torch.nn.Module] = []
        for k, (w, b) in enumerate(zip(net.weights, net.biases, strict=True)):
            lin = torch.nn.Linear(w.shape[1], w.shape[2], dtype=torch.float64)
            with torch.no_grad():
                lin.weight.copy_(w[g].T)
                lin.bias.copy_(b[g, 0])
            layers.append(lin)
            if k < len(net.weights) - 1:
                layers.append(torch.nn.ReLU())
        torch.testing.assert_close(got[g], torch.nn.Sequential(*layers)(x[g]),
                                   rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize(("episode", "average_last", "expected"), [
    (1500, 0.5, [800, 900, 1000, 1100, 1200, 1301, 1400, 1500]),  # 750 to 1500
    (800, 0.5, [400, 500, 600, 700, 800]),  # a run stopped earlier: its own last half
    (1000, 0.2, [800, 900, 1000]),
    (900, 1.0, [100, 200, 301, 400, 500, 600, 700, 800, 900]),
])
def test_averaged_snapshots_are_those_of_the_last_fraction_of_a_run_of_that_length(
        tmp_path: Path, episode: int, average_last: float, expected: list[int]) -> None:
    from mamtp.training.run import averaged_snapshots

    (tmp_path / "snapshots").mkdir()
    for e in [100, 200, 301, 400, 500, 600, 700, 800, 900, 1000, 1100, 1200, 1301, 1400, 1500]:
        (tmp_path / "snapshots" / f"policy_ep{e:06d}.pt").touch()
    got = averaged_snapshots(tmp_path, episode, average_last)
    assert [int(p.stem.removeprefix("policy_ep")) for p in got] == expected


@pytest.mark.parametrize(("by", "leader"), [("success", 1), ("score", 0)])
def test_final_leader_by_ranks_by_success_first_or_by_the_model_selection_score(
        tmp_path: Path, by: str, leader: int) -> None:
    """Stand-in evaluations (success, mean steps) of MATD3's candidates, by hand at 500 steps:
    own 0.99 / 220 (score 0.99 - 0.22 = 0.77), actor 0 0.98 / 180 (0.80), actor 1 1.00 / 240
    (0.76), actor 2 0.50 / 100 (0.40): success first takes actor 1, the score actor 0."""
    from mamtp.training.checkpoint import policy_payload, save_atomic
    from mamtp.training.run import pick_final_leader

    cfg = TrainConfig(algo="matd3", hidden=(8,), num_envs=2, eval_episodes=2,
                      final_leader="evaluated", final_leader_by=by)
    run = open_run((TaskConfig(), cfg), tmp_path / "run", 0, None, None, None, None)
    assert run.task.max_steps == 500
    path = tmp_path / "policy.pt"
    save_atomic(policy_payload(run.state.agent, cfg, run.task, -1, 0, 0, 0), path)
    results = iter([(0.99, 220.0), (0.98, 180.0), (1.0, 240.0), (0.5, 100.0)])

    def fake_eval(task, policy, episodes, seed=0, **kw):
        success, steps = next(results)
        return {"success_rate": success, "mean_steps_success": steps}

    best, successes, own = pick_final_leader(run.task, cfg, path, fake_eval)
    assert (best, successes, own) == (leader, [0.98, 1.0, 0.5], 0.99)


def test_final_leader_by_needs_the_evaluated_pick_in_one_line() -> None:
    with pytest.raises(TrainConfigError, match="final_leader_by.*final_leader = 'evaluated'"):
        TrainConfig(algo="matd3", final_leader_by="score")
    with pytest.raises(TrainConfigError, match="final_leader_by"):
        TrainConfig(algo="matd3", final_leader="evaluated", final_leader_by="fastest")
