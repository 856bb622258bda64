"""MATD3 / DAO-MATD3: batched == per-agent loop, DAO leader, checkpoints, resume, bad inputs."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest
import torch
from learner_batches import random_batch
from mamtp.training.checkpoint import save_atomic
from mamtp.training.config import TrainConfig, load_config, read_run_config, train_from_dict
from mamtp.training.evaluate import load_policy
from mamtp.training.matd3 import MATD3, pick_leader
from mamtp.training.replay import Batch
from mamtp.training.run import train

from mamtp.bench.loop_matd3 import LoopMATD3
from mamtp_mj.task import TaskConfig

TINY_TASK = TaskConfig(max_steps=25)  # short episodes: timeouts at 25 steps
TINY = TrainConfig(
    algo="dao-matd3", episodes=24, batch_size=32, replay_size=300, hidden=(16,), num_envs=4,
    warmup_steps=64, updates_per_step=0.25, dao_epsilon=4, eval_every=8, eval_episodes=4,
    checkpoint_every=8,
)


# ---- batched networks == a per-agent loop ----
@pytest.mark.parametrize(("n", "skip", "bound", "clip"), [
    (1, None, 0.0, 0.0), (3, None, 0.0, 0.0), (3, (7, 10.0), 0.0, 0.0),
    (3, (7, 2.0, 9, 5.0), 0.5, 0.0), (1, None, 0.0, 0.5), (3, None, 0.0, 0.5)])
def test_batched_update_equals_per_agent_loop(n: int, skip: tuple[float, ...] | None,
                                              bound: float, clip: float) -> None:
    d = 8 + 2 * (n - 1)
    cfg = TrainConfig(algo="matd3", hidden=(16, 8), batch_size=64, policy_delay=2, tau=0.1,
                      residual_bound=bound, pn_prior=bound > 0, critic_grad_clip=clip)
    batched = MATD3(n, d, cfg, seed=4, actor_skip=skip)
    loop = LoopMATD3(batched)
    free = MATD3(n, d, cfg.replace(critic_grad_clip=0.0), seed=4, actor_skip=skip)
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):  # two critic-only and two critic + actor + target steps
        batch, noise = random_batch(gen, 64, n, d), batched.smoothing_noise(64)
        a, b = batched.update(batch, noise), loop.update(batch, noise)
        free.update(batch, noise)
        assert a.keys() == b.keys()
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-5, abs=1e-5)
    # with a clip, it binds: unclipped, the same steps end elsewhere
    clipped_away = not torch.allclose(free.critic.weights[0], batched.critic.weights[0], atol=1e-4)
    assert clipped_away == bool(clip)
    for mine, ref in ((batched.actor, loop.actor), (batched.critic, loop.critic),
                      (batched.actor_target, loop.actor_target),
                      (batched.critic_target, loop.critic_target)):
        stacked = [p for pair in zip(mine.weights, mine.biases, strict=True) for p in pair]
        for x, y in zip(stacked, ref.to_stacked(), strict=True):
            torch.testing.assert_close(x.detach(), y, rtol=1e-5, atol=1e-6)
    # acting: every actor on its own observation, or the leader for everyone
    obs = np.random.default_rng(1).normal(size=(5, n, d)).astype(np.float32)
    own = batched.act(obs)
    for i in range(n):
        ref = loop.actor.forward_one(i, torch.from_numpy(obs[:, i]))[:, 0].detach().numpy()
        np.testing.assert_allclose(own[:, i], ref, rtol=1e-5, atol=1e-6)
    led = batched.act(obs, leader=n - 1)
    ref = loop.actor.forward_one(n - 1, torch.from_numpy(obs.reshape(-1, d)))[:, 0]
    np.testing.assert_allclose(led.reshape(-1), ref.detach().numpy(), rtol=1e-5, atol=1e-6)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_update_matches_cpu_up_to_float_noise() -> None:
    """--device cuda: the same initial networks (drawn on the CPU stream) and, for the same
    batches and smoothing noise, the same losses and weights as on the CPU up to float noise;
    a short CUDA run writes a policy that loads on the CPU."""
    cfg = TrainConfig(hidden=(16, 8), batch_size=64, policy_delay=2, tau=0.1)
    cpu = MATD3(3, 12, cfg, seed=4)
    gpu = MATD3(3, 12, cfg.replace(device="cuda"), seed=4)
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        batch, noise = random_batch(gen, 64, 3, 12), cpu.smoothing_noise(64)
        gpu.smoothing_noise(64)  # keep the two streams in step
        a = cpu.update(batch, noise)
        b = gpu.update(Batch(*(t.cuda() for t in batch)), noise.cuda())
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-4, abs=1e-5)
    for x, y in zip(cpu.actor.parameters(), gpu.actor.parameters(), strict=True):
        torch.testing.assert_close(x.detach(), y.detach().cpu(), rtol=1e-4, atol=1e-5)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_cuda_run_writes_a_policy_that_loads_on_the_cpu(tmp_path: Path) -> None:
    summary = train((TINY_TASK, TINY), tmp_path / "run", seed=0, episodes=8, progress=False,
                    device="cuda")
    assert summary["device"] == "cuda" and summary["episodes"] == 8
    policy = load_policy(tmp_path / "run" / "policy.pt", TINY_TASK)
    assert policy(np.zeros((2, 3, TINY_TASK.obs_dim), np.float32)).shape == (2, 3)


def test_a_pure_pursuit_skip_makes_a_zeroed_actor_a_pure_pursuit() -> None:
    """With a pure-pursuit skip (the pn_prior's pursuit share), a zeroed MLP is exactly
    tanh(alpha_iT / w_max)."""
    task = TaskConfig()
    agent = MATD3(3, task.obs_dim, TrainConfig(hidden=(8,)), actor_skip=(7, 10.0))
    with torch.no_grad():
        agent.actor.weights[-1].zero_()
        agent.actor.biases[-1].zero_()
    obs = np.zeros((2, 3, task.obs_dim), np.float32)
    obs[..., 7] = [[0.05, -0.01, 0.5], [0.0, 0.02, -0.3]]  # alpha_iT / pi
    expected = np.tanh(obs[..., 7] * np.pi / task.max_turn_per_step)
    np.testing.assert_allclose(agent.act(obs), expected, rtol=1e-6)


def test_pn_prior_actor_starts_as_the_scripted_pn_pursuer() -> None:
    """pn_prior: an untrained actor (zeroed output layer) is tanh of the PN turn, which is the
    scripted PN pursuer wherever that one does not saturate."""
    from mamtp.training.matd3 import actor_prior_skip

    from mamtp_mj.evaluation.scripted import proportional_navigation_policy

    task = TaskConfig(observe_rates=True)
    cfg = TrainConfig(hidden=(8,), pn_prior=True)
    skip = actor_prior_skip(cfg, task)
    np.testing.assert_allclose(skip, (7, 0.2 * np.pi / task.max_turn_per_step, task.obs_dim - 2, 5.0))
    agent = MATD3(3, task.obs_dim, cfg, actor_skip=skip)
    obs = np.zeros((4, 3, task.obs_dim), np.float32)
    rng = np.random.default_rng(1)
    obs[..., 7] = rng.uniform(-0.03, 0.03, (4, 3))  # alpha_iT / pi
    obs[..., -2] = rng.uniform(-0.05, 0.05, (4, 3))  # LOS rate / w_max
    pn = proportional_navigation_policy(task)(obs)
    np.testing.assert_allclose(agent.act(obs), np.tanh(pn), rtol=1e-5)


def test_pn_prior_needs_the_rates() -> None:
    from mamtp.training.config import TrainConfigError

    with pytest.raises(TrainConfigError, match="observe_rates"):
        TrainConfig(pn_prior=True).resolved(TaskConfig())
    with pytest.raises(TrainConfigError, match="unknown train key 'pursuit_prior'"):
        train_from_dict({"pn_prior": True, "pursuit_prior": True})  # the other prior went


def test_residual_bound_keeps_the_actor_within_reach_of_its_prior() -> None:
    """pre-activation = prior + bound * tanh(MLP): whatever the weights, |atanh(a) - prior| <=
    bound; a bound without a prior is refused."""
    from mamtp.training.config import TrainConfigError

    task = TaskConfig(observe_rates=True)
    cfg = TrainConfig(hidden=(8,), pn_prior=True, residual_bound=0.3)
    from mamtp.training.matd3 import actor_prior_skip

    agent = MATD3(3, task.obs_dim, cfg, actor_skip=actor_prior_skip(cfg, task))
    with torch.no_grad():
        for w in agent.actor.weights:
            w.normal_(0.0, 5.0)  # a wild residual
    obs = np.random.default_rng(2).normal(0.0, 0.03, (50, 3, task.obs_dim)).astype(np.float32)
    prior = 0.2 * obs[..., 7] * np.pi / task.max_turn_per_step + 5.0 * obs[..., -2]
    gap = np.arctanh(np.clip(agent.act(obs), -0.999999, 0.999999)) - prior
    assert np.abs(gap).max() <= 0.3 + 1e-4 and np.abs(gap).max() > 0.2
    with pytest.raises(TrainConfigError, match="prior"):
        TrainConfig(residual_bound=0.3)


def test_skip_pairs_round_trip_and_refuse_odd_lengths() -> None:
    from mamtp.training.networks import flat_skip, skip_pairs

    assert skip_pairs([7, 10.0, 13, 5.0]) == ((7, 10.0), (13, 5.0))
    assert flat_skip(skip_pairs((7, 10.0))) == [7, 10.0]
    assert skip_pairs(None) is None and skip_pairs([]) is None
    with pytest.raises(ValueError, match="pairs"):
        skip_pairs([7, 10.0, 13])


def test_actor_step_moves_only_actors_and_critic_step_only_critics() -> None:
    cfg = TrainConfig(hidden=(8,), batch_size=16, policy_delay=2)
    agent = MATD3(2, 10, cfg, seed=0)
    gen = torch.Generator().manual_seed(1)
    actor0 = [p.detach().clone() for p in agent.actor.parameters()]
    agent.update(random_batch(gen, 16, 2, 10))  # critic step only (delay 2)
    assert all(torch.equal(a, p) for a, p in zip(actor0, agent.actor.parameters(), strict=True))
    critic1 = [p.detach().clone() for p in agent.critic.parameters()]
    agent.update(random_batch(gen, 16, 2, 10))
    assert not all(torch.equal(a, p) for a, p in zip(actor0, agent.actor.parameters(),
                                                     strict=True))
    assert not all(torch.equal(a, p) for a, p in zip(critic1, agent.critic.parameters(),
                                                     strict=True))


# ---- DAO leader ----
def test_pick_leader_uses_only_the_last_epsilon_episodes() -> None:
    early = np.tile([100.0, 0.0, 0.0], (50, 1))  # pursuer 0 was best long ago
    recent = np.tile([1.0, 2.0, 3.0], (10, 1))
    recent[3] = [0.0, 12.0, 0.0]  # pursuer 1: mean 2 + 10/10 = 3.0 ties pursuer 2 -> lowest
    assert pick_leader(np.vstack([early, recent]), epsilon=10) == 1
    recent[3] = [0.0, 11.0, 3.0]
    assert pick_leader(np.vstack([early, recent]), epsilon=10) == 2
    assert pick_leader(np.vstack([early, recent]), epsilon=60) == 0
    with pytest.raises(ValueError):
        pick_leader(np.zeros((0, 3)), 5)


# ---- runs: metrics, checkpoints, resume ----
def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("runs") / "tiny"
    summary = train((TINY_TASK, TINY), run, seed=3, episodes=16, progress=False)
    assert summary["episodes"] == 16  # exactly the number asked
    return run


@pytest.mark.slow
def test_run_folder_contents(tiny_run: Path) -> None:
    for name in ("config.toml", "metrics.csv", "checkpoint.pt", "replay.pt", "policy.pt",
                 "policy_best.pt",
                 "returns.png", "steps.png", "run.json"):
        assert (tiny_run / name).is_file(), name
    task, cfg = load_config(tiny_run / "config.toml")
    assert task == TINY_TASK and cfg == TINY.replace(episodes=16)
    rows = _rows(tiny_run)
    assert [int(r["episode"]) >= 8 * (k + 1) for k, r in enumerate(rows)] == [True] * len(rows)
    assert {"success_rate", "mean_steps_success", "collision_rate", "timeout_rate",
            "return_p0", "return_p2", "train_return_p1", "leader"} <= set(rows[0])
    # 4 envs of 25 steps fill the 300-slot buffer within 3 steps of episodes: DAO leads
    assert int(rows[-1]["leader"]) in (0, 1, 2)
    # one snapshot per evaluation, named by its episode
    snaps = sorted(p.name for p in (tiny_run / "snapshots").iterdir())
    assert snaps == [f"policy_ep{int(r['episode']):06d}.pt" for r in rows]


def test_checkpoint_round_trips_with_weights_only(tiny_run: Path) -> None:
    state = torch.load(tiny_run / "checkpoint.pt", weights_only=True)
    cfg = TINY.replace(episodes=16)
    agent = MATD3(3, TINY_TASK.obs_dim, cfg, actor_skip=tuple(state["actor_skip"]))
    agent.load_state_dict(state["agent"])
    obs = np.random.default_rng(0).normal(size=(6, 3, TINY_TASK.obs_dim)).astype(np.float32)
    leader = int(state["leader"])
    policy = load_policy(tiny_run / "policy.pt", TINY_TASK)
    np.testing.assert_allclose(policy(obs), agent.act(obs, leader=leader), rtol=1e-6, atol=1e-6)
    small = torch.load(tiny_run / "policy.pt", weights_only=True)
    assert "agent" not in small and small["kind"] == "policy"


@pytest.mark.slow
def test_resume_continues_episode_count_and_metrics(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train((TINY_TASK, TINY), run, seed=1, episodes=8, progress=False)
    first = _rows(run)
    summary = train(None, resume=run, episodes=16, progress=False)
    rows = _rows(run)
    assert rows[: len(first)] == first
    assert len(rows) > len(first)
    assert int(rows[-1]["episode"]) == 16 and summary["episodes"] == 16
    assert int(rows[-1]["env_steps"]) > int(first[-1]["env_steps"])
    assert float(rows[-1]["wall_s"]) >= float(first[-1]["wall_s"])
    with open(run / "metrics.csv") as fh:
        assert fh.read().count("episode,") == 1  # one header
    with pytest.raises(ValueError, match="already at episode"):
        train(None, resume=run, episodes=8, progress=False)


# ---- bad inputs: one-line errors ----
def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and msg
    return msg


def test_occupied_out_dir_is_refused(tmp_path: Path) -> None:
    (tmp_path / "something").write_text("x")
    with pytest.raises(ValueError) as exc:
        train((TINY_TASK, TINY), tmp_path, episodes=4, progress=False)
    assert "already holds" in _one_line(exc)
    assert (tmp_path / "something").read_text() == "x"
    with pytest.raises(ValueError) as exc:
        train(None, resume=tmp_path / "nothing", progress=False)
    assert "no run" in _one_line(exc)
    if not torch.cuda.is_available():
        with pytest.raises(ValueError) as exc:
            train((TINY_TASK, TINY), tmp_path / "new", episodes=4, progress=False, device="cuda")
        assert "CUDA" in _one_line(exc)
        assert not (tmp_path / "new").exists()


def test_bad_checkpoints_are_refused(tmp_path: Path, tiny_run: Path) -> None:
    with pytest.raises(ValueError) as exc:
        load_policy(tmp_path / "missing.pt", TINY_TASK)
    assert "does not exist" in _one_line(exc)
    foreign = tmp_path / "foreign.pt"
    save_atomic({"state_dict": torch.zeros(3)}, foreign)
    with pytest.raises(ValueError) as exc:
        load_policy(foreign, TINY_TASK)
    assert "is not a mamtp checkpoint (" in _one_line(exc)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes((tiny_run / "policy.pt").read_bytes()[:300])
    with pytest.raises(ValueError) as exc:
        load_policy(truncated, TINY_TASK)
    assert "is not a mamtp checkpoint (a truncated" in _one_line(exc)
    text = tmp_path / "text.pt"
    text.write_text("hello")
    with pytest.raises(ValueError):
        load_policy(text, TINY_TASK)
    with pytest.raises(ValueError) as exc:
        load_policy(tiny_run / "policy.pt", TaskConfig(n_pursuers=4, n_evaders=4))
    assert "n_pursuers=4" in _one_line(exc)
    with pytest.raises(ValueError) as exc:  # the same team, with the rate entries
        load_policy(tiny_run / "policy.pt", TINY_TASK.replace(observe_rates=True))
    assert "observe_rates=false" in _one_line(exc)
    # the shipped policy (3 pursuers with the rates: 14 values) on 4 pursuers with the rates
    # (16) or without them (14, the same length): refused either way, never misread
    for rates in (True, False):
        with pytest.raises(ValueError) as exc:
            load_policy(None, TaskConfig(n_pursuers=4, n_evaders=4, observe_rates=rates))
        assert ("n_pursuers=4" if rates else "observe_rates=false") in _one_line(exc)


def test_a_policy_file_from_before_the_rates_and_the_bound_still_loads(
        tmp_path: Path, tiny_run: Path) -> None:
    """Older files have no actor_residual_bound and no observe_rates in their task."""
    data = torch.load(tiny_run / "policy.pt", weights_only=True)
    assert data["actor_skip"] == []  # no prior
    old = {k: v for k, v in data.items() if k != "actor_residual_bound"}
    old["task"] = {k: v for k, v in data["task"].items() if k != "observe_rates"}
    save_atomic(old, tmp_path / "old.pt")
    obs = np.random.default_rng(3).normal(size=(4, 3, TINY_TASK.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(load_policy(tmp_path / "old.pt", TINY_TASK)(obs),
                                  load_policy(tiny_run / "policy.pt", TINY_TASK)(obs))
    with pytest.raises(ValueError, match="observe_rates=false"):
        load_policy(tmp_path / "old.pt", TINY_TASK.replace(observe_rates=True))


def test_bad_prior_settings_are_refused() -> None:
    from mamtp.training.config import TrainConfigError
    from mamtp.training.networks import StackedMLP

    for bad in ({"pn_prior": "false"}, {"pn_prior": True, "pn_gain": -1.0},
                {"pn_gain": 3.0}, {"pursuit_prior": 1}):
        with pytest.raises(TrainConfigError):
            train_from_dict(bad)
    with pytest.raises(ValueError, match="input entry"):
        StackedMLP(1, [12, 4, 1], skip=(12, 5.0))
    with pytest.raises(ValueError, match="residual_bound"):
        StackedMLP(1, [12, 4, 1], skip=(7, 5.0), residual_bound=float("nan"))


def test_unknown_config_keys_are_refused(tmp_path: Path) -> None:
    cfg = tmp_path / "c.toml"
    cfg.write_text("[task]\nn_pursuers = 3\n[train]\nbatch = 10\n")
    with pytest.raises(ValueError) as exc:
        load_config(cfg)
    assert "'batch'" in _one_line(exc)
    cfg.write_text("[task]\nspeed = 3\n")
    with pytest.raises(ValueError) as exc:
        load_config(cfg)
    assert "'speed'" in _one_line(exc)
    cfg.write_text("[tasks]\n")
    with pytest.raises(ValueError) as exc:
        load_config(cfg)
    assert "'tasks'" in _one_line(exc)
    with pytest.raises(ValueError) as exc:
        train_from_dict({"algo": "maddpg"})
    assert "maddpg" in _one_line(exc)
    with pytest.raises(ValueError):
        train_from_dict({"hidden": [0]})


def test_config_defaults_are_the_papers() -> None:
    cfg = TrainConfig()
    assert (cfg.gamma, cfg.batch_size, cfg.actor_lr, cfg.critic_lr) == (0.95, 1024, 1e-3, 1e-3)
    assert (cfg.episodes, cfg.dao_epsilon, cfg.policy_delay) == (10_000, 100, 2)
    assert cfg.resolved(TaskConfig()).replay_size == 100_000
    assert cfg.resolved(TaskConfig(n_pursuers=7, n_evaders=7)).replay_size == 200_000


def test_shipped_config_loads() -> None:
    root = Path(__file__).resolve().parents[2]
    task, cfg = load_config(root / "configs" / "train" / "3v3_dao_matd3.toml")
    assert task.n_pursuers == 3 and cfg.algo == "dao-matd3"
    # the shipped policy's config: the rate entries and a bounded residual on PN
    shipped_task, shipped = load_config(root / "configs" / "train" / "3v3_dao_matd3_pn.toml")
    assert shipped_task == task.replace(observe_rates=True)
    assert shipped.pn_prior and shipped.residual_bound == 0.25 and shipped.algo == "dao-matd3"
    run_task, run = read_run_config(root / "training" / "shipped" / "config.toml")  # an older file
    assert run_task == shipped_task and run == shipped


def test_update_rate_benchmark_reports_both_variants() -> None:
    from mamtp.bench.train import updates_per_second

    out = updates_per_second(TrainConfig(hidden=(8,), batch_size=16), 3, 12, seconds=0.05,
                             rounds=1)
    assert out["updates_per_s_batched"] > 0 and out["updates_per_s_loop"] > 0
    assert out["batching_speedup"] == pytest.approx(
        out["updates_per_s_batched"] / out["updates_per_s_loop"])


def test_turn_penalty_shapes_the_training_reward_by_hand() -> None:
    from mamtp.training.run import shaped_reward

    rew = np.array([[1.0, 2.0, 3.0]], dtype=np.float32)
    obs = np.zeros((1, 3, TINY_TASK.obs_dim), dtype=np.float32)
    obs[0, :, 2] = [1.0, -1.0, 0.5]  # the last actions
    act = np.array([[-1.0, -1.0, 3.0]])  # 3.0 is clipped to 1.0
    out = shaped_reward(rew, act, obs, 0.25)
    # changes -2, 0, +0.5 -> penalties 0.25 * 4, 0, 0.25 * 0.25
    np.testing.assert_allclose(out, [[0.0, 2.0, 3.0 - 0.0625]])
    with pytest.raises(ValueError, match="turn_penalty"):
        TINY.replace(turn_penalty=-0.1)
