"""Exact resume: a run killed with SIGKILL at any moment and resumed ends bit for bit where the
run never interrupted ends (policy.pt, policy_best.pt, snapshots, metrics.csv but wall_s,
run.json but wall time, the final checkpoint), for MATD3 and DAO, one seed alone, seeds side
by side and a sweep unit's learner; a damaged or mismatched newest checkpoint pair falls
back to the previous one; an old checkpoint resumes with the old rule, said in one line.

The killed runs are subprocesses of tests/training/resume_child.py.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import torch
from mamtp.training.checkpoint import CHECKPOINT_NAMES, REPLAY_NAMES, read_training
from mamtp.training.config import load_config
from mamtp.training.learners import LEARNERS, Learner, Run
from mamtp.training.run import train

CHILD = Path(__file__).with_name("resume_child.py")
TASK = {"max_steps": 25}  # 3v3, timeouts at 25 steps
BASE = {"episodes": 24, "batch_size": 32, "replay_size": 300, "hidden": [16], "num_envs": 4,
        "warmup_steps": 64, "updates_per_step": 0.25, "eval_every": 8, "eval_episodes": 4,
        "checkpoint_every": 8}  # checkpoints and evaluations at 8, 16, 24
TRAIN = {
    "matd3": {**BASE, "algo": "matd3"},
    # DAO's evaluated pick (pick_due), averaging
    "dao": {**BASE, "algo": "dao-matd3", "dao_epsilon": 4, "dao_leader_pick": "evaluated",
            "average_last": 0.5},
}
SEEDS = (3, 8)


def _config(algo: str) -> Any:
    return load_config({"task": TASK, "train": TRAIN[algo]})


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The runs never interrupted: (algo, seed) -> run folder (made on first use)."""
    root = tmp_path_factory.mktemp("reference")
    made: dict[tuple[str, int], Path] = {}

    def get(algo: str, seed: int) -> Path:
        if (algo, seed) not in made:
            made[algo, seed] = root / f"{algo}_{seed}"
            train(_config(algo), made[algo, seed], seed=seed, progress=False)
        return made[algo, seed]

    return get


def _kill_child(tmp_path: Path, algo: str, dirs: list[Path], kill: str, at: int,
                seeds: tuple[int, ...] = SEEDS[:1], resume: bool = False) -> None:
    """Run resume_child.py to its SIGKILL."""
    spec = tmp_path / f"spec_{kill}_{at}.json"
    spec.write_text(json.dumps({"task": TASK, "train": TRAIN[algo], "dirs": [str(d) for d in dirs],
                                "seeds": list(seeds), "resume": resume, "kill": kill, "at": at}))
    proc = subprocess.run([sys.executable, str(CHILD), str(spec)], capture_output=True, text=True,
                          timeout=120, env={**os.environ, "PYTHONHASHSEED": "0"})
    # it died of its SIGKILL (a SIGTERM: it checkpointed and stopped)
    assert proc.returncode == (130 if kill == "sigterm" else -9), proc.stderr[-2000:]


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / "metrics.csv", newline="") as fh:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(fh)]


def _equal_tree(a: Any, b: Any, where: str) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            _equal_tree(a[key], b[key], f"{where}.{key}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for x, y in zip(a, b, strict=True):
            _equal_tree(x, y, where)
    elif isinstance(a, torch.Tensor):
        assert a.dtype == b.dtype and torch.equal(a, b), \
            f"{where}: max difference {(a.double() - b.double()).abs().max()}"
    else:
        assert a == b, where


def _assert_same_end(ref: Path, got: Path) -> None:
    """The same delivered files, bit for bit, and the same records but wall time."""
    assert _rows(got) == _rows(ref)
    for name in ("policy.pt", "policy_best.pt"):
        _equal_tree(torch.load(ref / name, weights_only=True),
                    torch.load(got / name, weights_only=True), name)
    snaps = sorted(p.name for p in (ref / "snapshots").iterdir())
    assert sorted(p.name for p in (got / "snapshots").iterdir()) == snaps
    for name in snaps:
        _equal_tree(torch.load(ref / "snapshots" / name, weights_only=True),
                    torch.load(got / "snapshots" / name, weights_only=True), name)
    a, b = read_training(ref), read_training(got)
    for key in ("agent", "replay", "actor", "recent_returns", "recent_steps", "recent_success",
                "episode", "env_steps", "leader", "dao_period", "best_score", "resume"):
        _equal_tree(a[key], b[key], f"checkpoint:{key}")
    ja, jb = (json.loads((d / "run.json").read_text()) for d in (ref, got))
    for key in ("wall_s", "s_per_100_episodes"):
        ja.pop(key), jb.pop(key)
    assert ja == jb


def _one_line(err: str, *words: str) -> None:
    lines = [ln for ln in err.splitlines() if ln.startswith("resume:")]
    assert len(lines) == 1, err
    assert all(w in lines[0] for w in words), lines[0]


# ---- one seed ----
@pytest.mark.slow
@pytest.mark.parametrize(("algo", "kill", "at"), [
    ("matd3", "after_step", 10),  # between the checkpoints at 8 and 16
    ("dao", "in_evaluation", 16),  # the evaluation at 16 written, its checkpoint not
    ("dao", "before_step", 24),  # the last step: its evaluation and checkpoint not made
    ("matd3", "in_pair", 16),  # replay.new.pt written, checkpoint.new.pt not
    ("dao", "in_rotation", 16),  # checkpoint.pt new, its replay still replay.new.pt
    ("dao", "sigterm", 10),  # a checkpoint mid-schedule, at the SIGTERM
])
def test_killed_and_resumed_ends_as_never_interrupted(tmp_path: Path, reference: Any, algo: str,
                                                      kill: str, at: int,
                                                      capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    _kill_child(tmp_path, algo, [run], kill, at)
    assert not (run / "run.json").exists()
    if kill == "sigterm":  # checkpointed where it stopped, not at the schedule's last one
        assert read_training(run)["episode"] >= at
    train(None, resume=run, progress=False)
    _assert_same_end(reference(algo, SEEDS[0]), run)
    err = capsys.readouterr().err
    if kill == "in_rotation":  # the newest pair under its unrotated names: said in one line
        _one_line(err, "checkpoint.pt + replay.new.pt")
        _assert_two_pairs(run)
    else:
        assert "resume:" not in err


@pytest.mark.slow
def test_killed_after_its_last_checkpoint_only_finishes(tmp_path: Path, reference: Any) -> None:
    """Killed between the final checkpoint and run.json: the resume writes the final files."""
    run = tmp_path / "run"
    _kill_child(tmp_path, "dao", [run], "after_step", 24)
    train(None, resume=run, progress=False)
    _assert_same_end(reference("dao", SEEDS[0]), run)


@pytest.mark.slow
def test_killed_twice_ends_as_never_interrupted(tmp_path: Path, reference: Any) -> None:
    run = tmp_path / "run"
    _kill_child(tmp_path, "matd3", [run], "after_step", 5)
    _kill_child(tmp_path, "matd3", [run], "in_evaluation", 16, resume=True)
    train(None, resume=run, progress=False)
    _assert_same_end(reference("matd3", SEEDS[0]), run)


@pytest.mark.slow
def test_torch_global_stream_is_not_part_of_a_run(tmp_path: Path, reference: Any) -> None:
    """Nothing in a run draws from torch's global stream (the checkpoint need not hold it)."""
    torch.manual_seed(12345)
    torch.rand(7)
    train(_config("matd3"), tmp_path / "run", seed=SEEDS[0], progress=False)
    _assert_same_end(reference("matd3", SEEDS[0]), tmp_path / "run")


# ---- damaged checkpoints ----
def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _swap_in_previous_replay(run: Path) -> None:
    shutil.copyfile(run / "replay.prev.pt", run / "replay.pt")  # a pair that does not match


@pytest.fixture(scope="module")
def killed_at_18(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A MATD3 run killed at episode 18, after its checkpoints at 8 and 16 (not to be changed:
    each test damages a copy)."""
    root = tmp_path_factory.mktemp("killed")
    run = root / "run"
    _kill_child(root, "matd3", [run], "after_step", 18)
    assert read_training(run)["episode"] >= 16
    return run


@pytest.mark.slow
@pytest.mark.parametrize(("damage", "words"), [
    (lambda run: _truncate(run / "checkpoint.pt"), ("truncated or damaged", "checkpoint.prev.pt")),
    (lambda run: (run / "checkpoint.pt").unlink(), ("does not exist", "checkpoint.prev.pt")),
    (_swap_in_previous_replay, ("no matching replay", "checkpoint.prev.pt + replay.pt", "episode 8")),
    (lambda run: _truncate(run / "replay.pt"), ("no matching replay", "checkpoint.prev.pt")),
])
def test_a_damaged_newest_pair_resumes_from_the_previous(tmp_path: Path, reference: Any,
                                                         killed_at_18: Path,
                                                         damage: Any, words: tuple[str, ...],
                                                         capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    shutil.copytree(killed_at_18, run)  # one killed run, damaged in each case its own way
    damage(run)
    train(None, resume=run, progress=False)
    _one_line(capsys.readouterr().err, *words)
    _assert_same_end(reference("matd3", SEEDS[0]), run)
    _assert_two_pairs(run)


def _assert_two_pairs(run: Path) -> None:
    """The folder holds two complete pairs again, the newest under the usual names."""
    tokens = {name: torch.load(run / name, weights_only=True)["token"]
              for name in (*CHECKPOINT_NAMES[1:], *REPLAY_NAMES[1:])}
    assert tokens["checkpoint.pt"] == tokens["replay.pt"]
    assert tokens["checkpoint.prev.pt"] == tokens["replay.prev.pt"] != tokens["checkpoint.pt"]
    assert not any((run / name).exists() for name in ("checkpoint.new.pt", "replay.new.pt"))


@pytest.mark.slow
def test_no_complete_pair_is_refused_in_one_line(tmp_path: Path) -> None:
    run = tmp_path / "run"
    _kill_child(tmp_path, "matd3", [run], "after_step", 10)  # one checkpoint, at 8
    _truncate(run / "checkpoint.pt")
    with pytest.raises(ValueError, match="no complete checkpoint pair") as info:
        train(None, resume=run, progress=False)
    assert "\n" not in str(info.value)


# ---- old run folders ----
def _make_old(run: Path) -> None:
    """The checkpoint pair as this code wrote it before exact resume: no token, no resume
    state, no previous pair."""
    for name in ("checkpoint.prev.pt", "replay.prev.pt"):
        (run / name).unlink(missing_ok=True)
    for name in ("checkpoint.pt", "replay.pt"):
        data = torch.load(run / name, weights_only=True)
        data.pop("token"), data.pop("resume", None)
        torch.save(data, run / name)


@pytest.mark.slow
def test_an_old_checkpoint_resumes_with_the_old_rule_said_once(
        tmp_path: Path, reference: Any, capsys: pytest.CaptureFixture) -> None:
    run = tmp_path / "run"
    _kill_child(tmp_path, "dao", [run], "after_step", 10)
    _make_old(run)
    twin = tmp_path / "twin"
    shutil.copytree(run, twin)
    train(None, resume=run, progress=False)
    _one_line(capsys.readouterr().err, "predates exact resume", "re-seeded from (seed, episode)")
    train(None, resume=twin, progress=False)  # the old rule is reproducible
    _assert_same_end(run, twin)
    ref = torch.load(reference("dao", SEEDS[0]) / "policy.pt", weights_only=True)["actor"]
    got = torch.load(run / "policy.pt", weights_only=True)["actor"]
    assert any(not torch.equal(ref[k], got[k]) for k in ref)  # and it is not the exact rule
    assert set(CHECKPOINT_NAMES[1:]) <= {p.name for p in run.iterdir()}  # its next saves: pairs
    assert set(REPLAY_NAMES[1:]) <= {p.name for p in run.iterdir()}


# ---- seeds side by side, a sweep unit's learner ----
@pytest.mark.slow
@pytest.mark.parametrize(("algo", "kill", "at"), [
    ("matd3", "before_step", 3),  # before the first checkpoint: the unit starts afresh
    ("dao", "after_step", 10),
    ("matd3", "in_evaluation", 16),
])
def test_side_by_side_killed_and_resumed_as_a_sweep_unit(tmp_path: Path, reference: Any,
                                                         algo: str, kill: str, at: int) -> None:
    dirs = [tmp_path / f"seed{s}" for s in SEEDS]
    _kill_child(tmp_path, algo, dirs, kill, at, seeds=SEEDS)
    LEARNERS[Learner.MATD3].train(TASK, TRAIN[algo], [Run(s, d) for s, d in zip(SEEDS, dirs,
                                                                               strict=True)])
    for s, d in zip(SEEDS, dirs, strict=True):
        _assert_same_end(reference(algo, s), d)


@pytest.mark.slow
def test_a_side_by_side_checkpoint_resumes_alone(tmp_path: Path, reference: Any) -> None:
    """A seed's checkpoint holds its own environments: it resumes alone as well."""
    dirs = [tmp_path / f"seed{s}" for s in SEEDS]
    _kill_child(tmp_path, "dao", dirs, "after_step", 12, seeds=SEEDS)
    for s, d in zip(SEEDS, dirs, strict=True):
        train(None, resume=d, progress=False)
        _assert_same_end(reference("dao", s), d)
