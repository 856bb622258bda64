"""Seeds side by side (training/side_by_side.py): each seed's run folder is the one it gets
trained alone, bit for bit; the stacked update equals K separate ones; resume; signals."""

from __future__ import annotations

import copy
import csv
import json
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from learner_batches import random_batch, step_alone_and_stacked
from mamtp.training.config import TrainConfig
from mamtp.training.matd3 import MATD3, StackedMATD3
from mamtp.training.run import RunError, train
from mamtp.training.side_by_side import train_side_by_side

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.task import TaskConfig

TASK = TaskConfig(max_steps=25)  # short episodes: timeouts at 25 steps
# the replay (300) fills after 75 steps (about 12 episodes): DAO picks leaders within the run
CFG = TrainConfig(
    algo="dao-matd3", episodes=24, batch_size=32, replay_size=300, hidden=(16,), num_envs=4,
    warmup_steps=64, updates_per_step=0.25, dao_epsilon=4, eval_every=8, eval_episodes=4,
    checkpoint_every=8,
)
SEEDS = (0, 5, 11)


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / "metrics.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def _assert_same_run(alone: Path, side: Path) -> None:
    """The same metrics.csv (but wall_s) as text, the same actors and full state, bit for bit."""
    assert _rows(alone) == _rows(side)
    assert (alone / "config.toml").read_text() == (side / "config.toml").read_text()
    for name in ("policy.pt", "policy_best.pt", "checkpoint.pt", "replay.pt"):
        a = torch.load(alone / name, weights_only=True)
        b = torch.load(side / name, weights_only=True)
        for key in ("actor", "agent", "replay"):
            if key in a:
                _assert_equal_tree(a[key], b[key], f"{name}:{key}")
        if name != "replay.pt":
            assert a["episode"] == b["episode"] and a["env_steps"] == b["env_steps"]
    assert sorted(p.name for p in (alone / "snapshots").iterdir()) == sorted(
        p.name for p in (side / "snapshots").iterdir())
    ja, jb = (json.loads((d / "run.json").read_text()) for d in (alone, side))
    for key in ("wall_s", "s_per_100_episodes"):
        ja.pop(key), jb.pop(key)
    assert ja == jb


def _assert_equal_tree(a: Any, b: Any, where: str, exact: bool = True) -> None:
    """Equal trees; tensors bit for bit (``exact``) or to float32 rounding."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _assert_equal_tree(a[key], b[key], f"{where}.{key}", exact)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for x, y in zip(a, b, strict=True):
            _assert_equal_tree(x, y, where, exact)
    elif isinstance(a, torch.Tensor) and not exact and a.is_floating_point():
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6, msg=where)
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a, b), f"{where}: max difference {(a.double() - b.double()).abs().max()}"
    else:
        assert a == b, where


# ---- the stacked learner ----
@pytest.mark.parametrize(("skip", "bound", "clip"),
                         [(None, 0.0, 0.0), ((7, 2.0, 9, 5.0), 0.25, 0.0), (None, 0.0, 0.5)])
def test_stacked_update_and_actions_equal_k_separate_learners(skip: Any, bound: float,
                                                              clip: float) -> None:
    n, d, k = 3, 12, 3
    cfg = TrainConfig(algo="matd3", hidden=(32, 16), batch_size=64, policy_delay=2, tau=0.1,
                      residual_bound=bound, pn_prior=bound > 0, critic_grad_clip=clip)
    alone = [MATD3(n, d, cfg, seed=s, actor_skip=skip) for s in range(k)]
    gen = torch.Generator().manual_seed(0)
    for agent in alone:  # stacked with Adam moments already there
        agent.update(random_batch(gen, 64, n, d))
    side = [copy.deepcopy(a) for a in alone]
    stack = StackedMATD3(side)
    step_alone_and_stacked(alone, stack, gen, steps=5, b=64)
    for j in range(k):
        # bit for bit, but with clipping: the per-network norms are sums whose rounding
        # depends on the tensor shapes (float tolerance)
        _assert_equal_tree(alone[j].state_dict(), stack.sync(j).state_dict(), f"learner {j}",
                           exact=not clip)
    obs = np.random.default_rng(0).normal(size=(k, 16, n, d)).astype(np.float32)
    leaders = [None, 2, 0]
    means = stack.act_mean(torch.as_tensor(obs), list(range(k)), leaders)
    for j in range(k):
        mine, theirs = alone[j].act(obs[j], leader=leaders[j]), means[j].numpy()
        assert np.array_equal(mine, theirs) or (clip and np.allclose(mine, theirs, atol=1e-6))



@pytest.mark.parametrize("clip", [0.0, 0.5])
def test_a_stack_of_one_is_the_learner_alone_bit_for_bit(clip: float) -> None:
    """K = 1 is one learner's own layout: the one update gives the same bits either way,
    with clipping too (the same shapes, so the same per-network norm sums)."""
    cfg = TrainConfig(algo="matd3", hidden=(16, 8), batch_size=32, policy_delay=2, tau=0.1,
                      critic_grad_clip=clip)
    alone = MATD3(3, 12, cfg, seed=7)
    stack = StackedMATD3([copy.deepcopy(alone)])
    step_alone_and_stacked([alone], stack, torch.Generator().manual_seed(3), steps=4, b=32)
    _assert_equal_tree(alone.state_dict(), stack.sync(0).state_dict(), "learner 0")

# ---- whole runs ----
@pytest.mark.slow
@pytest.mark.parametrize(("algo", "schedule", "extra"), [
    ("matd3", "constant", {}), ("dao-matd3", "constant", {}), ("matd3", "linear", {}),
    ("dao-matd3", "constant", {"dao_leader_pick": "evaluated"})])
def test_seeds_side_by_side_give_the_runs_they_give_alone(tmp_path: Path, algo: str,
                                                          schedule: str, extra: dict) -> None:
    # pursuer-pursuer collisions judged at 0.7 m: episodes end early and unevenly, so the three
    # learners reach their totals at different steps (seed 5 first, all learning by then); a
    # replay of 80 fills after 20 steps: DAO leads from the first evaluations on. The linear
    # schedule steps every 1.2 episodes: learners at other episodes learn at other rates
    cfg = CFG.replace(algo=algo, collision_margin=0.5, replay_size=80, warmup_steps=32,
                      lr_schedule=schedule, **extra)
    for s in SEEDS:
        train((TASK, cfg), tmp_path / f"alone{s}", seed=s, progress=False)
    side = [tmp_path / f"side{s}" for s in SEEDS]
    summaries = train_side_by_side((TASK, cfg), side, SEEDS)
    assert [r["seed"] for r in summaries] == list(SEEDS)
    for s in SEEDS:
        _assert_same_run(tmp_path / f"alone{s}", tmp_path / f"side{s}")
    if algo == "dao-matd3":  # DAO picked leaders within the run
        assert any(int(r["leader"]) >= 0 for s in SEEDS for r in _rows(tmp_path / f"side{s}"))
    steps = {json.loads((tmp_path / f"side{s}" / "run.json").read_text())["env_steps"]
             for s in SEEDS}
    assert len(steps) > 1  # the learners reached their totals at different steps


@pytest.mark.slow
def test_resume_side_by_side_equals_resuming_alone(tmp_path: Path) -> None:
    seeds = SEEDS[:2]
    for s in seeds:
        train((TASK, CFG), tmp_path / f"alone{s}", seed=s, episodes=12, progress=False)
        train(None, resume=tmp_path / f"alone{s}", episodes=24, progress=False)
    side = [tmp_path / f"side{s}" for s in seeds]
    train_side_by_side((TASK, CFG), side, seeds, episodes=12)
    train_side_by_side(None, side, episodes=24, resume=True)
    for s in seeds:
        _assert_same_run(tmp_path / f"alone{s}", tmp_path / f"side{s}")


@pytest.mark.slow
def test_resume_at_different_episodes_is_refused_in_one_line(tmp_path: Path) -> None:
    train((TASK, CFG), tmp_path / "a", seed=0, episodes=4, progress=False)
    train((TASK, CFG), tmp_path / "b", seed=1, episodes=8, progress=False)
    with pytest.raises(RunError) as exc:
        train_side_by_side(None, [tmp_path / "a", tmp_path / "b"], episodes=12, resume=True)
    msg = str(exc.value)
    assert "\n" not in msg and "[4, 8]" in msg and "resume each alone" in msg


def test_bad_folders_or_seeds_are_refused_before_anything_is_written(tmp_path: Path) -> None:
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("x")
    with pytest.raises(RunError, match="already holds files"):
        train_side_by_side((TASK, CFG), [tmp_path / "new", tmp_path / "full"], [0, 1])
    assert not (tmp_path / "new").exists()
    with pytest.raises(RunError, match="one seed per run folder"):
        train_side_by_side((TASK, CFG), [tmp_path / "new"], [0, 1])
    with pytest.raises(RunError, match="must differ"):
        train_side_by_side((TASK, CFG), [tmp_path / "new", tmp_path / "new"], [0, 1])


@pytest.mark.slow
def test_a_signal_checkpoints_every_learner_then_interrupts(tmp_path: Path) -> None:
    calls = {"n": 0}

    def evaluate_fn(*args: Any, **kwargs: Any) -> dict:
        calls["n"] += 1
        if calls["n"] == 1:
            signal.raise_signal(signal.SIGINT)
        return evaluate_2d(*args, **kwargs)

    before = signal.getsignal(signal.SIGINT)
    side = [tmp_path / "a", tmp_path / "b"]
    cfg = CFG.replace(checkpoint_every=1000, eval_every=4)  # no periodic checkpoint
    with pytest.raises(KeyboardInterrupt):
        train_side_by_side((TASK, cfg), side, [0, 1], episodes=40, evaluate_fn=evaluate_fn)
    assert signal.getsignal(signal.SIGINT) == before
    for d in side:
        assert (d / "checkpoint.pt").is_file() and (d / "replay.pt").is_file()
        assert 4 <= torch.load(d / "checkpoint.pt", weights_only=True)["episode"] < 40
        assert train(None, resume=d, progress=False)["episodes"] == 40


@pytest.mark.slow
def test_the_benchmark_reports_the_seed_batch_speedup(tmp_path: Path) -> None:
    from mamtp.training.config import config_to_toml

    from mamtp.bench.train import seed_batch_speedup, stacked_update_speedup

    (tmp_path / "tiny.toml").write_text(config_to_toml(TASK, CFG))
    out = seed_batch_speedup(2, episodes=8, config=tmp_path / "tiny.toml")
    assert out["seed_batch_speedup_2"] > 0 and out["seed_batch_episodes"] == 8
    assert len(out["seed_batch_updates_per_seed"]) == 2
    assert stacked_update_speedup(CFG, 3, TASK.obs_dim, k=2, seconds=0.05, rounds=1) > 0
