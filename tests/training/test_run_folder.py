"""Run folders: interrupts (SIGINT, SIGTERM), resume checks, exact episode counts, the replay
file's size, output checks, learning-curve plots, foreign checkpoints, the run summary."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from mamtp.training.checkpoint import CheckpointError, save_atomic
from mamtp.training.config import TrainConfig, config_to_toml, load_config
from mamtp.training.evaluate import checkpoint_info, load_policy
from mamtp.training.replay import ReplayBuffer
from mamtp.training.run import RunError, evaluation_score, train

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.task import TaskConfig

TASK = TaskConfig(max_steps=25)  # short episodes: timeouts at 25 steps
CFG = TrainConfig(
    algo="dao-matd3", episodes=24, batch_size=32, replay_size=300, hidden=(16,), num_envs=4,
    warmup_steps=64, updates_per_step=0.25, dao_epsilon=4, eval_every=8, eval_episodes=4,
    checkpoint_every=8,
)
ROOT = Path(__file__).resolve().parents[2]


def _rows(run: Path) -> list[dict[str, str]]:
    with open(run / "metrics.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert msg and "\n" not in msg
    return msg


def _signal_at_evaluation(sig: int, at: int = 1):
    """An evaluate_fn that sends ``sig`` to this process during its ``at``-th call."""
    calls = {"n": 0}

    def evaluate_fn(*args: Any, **kwargs: Any) -> dict:
        calls["n"] += 1
        if calls["n"] == at:
            signal.raise_signal(sig)
        return evaluate_2d(*args, **kwargs)

    return evaluate_fn


# ---- 2. interrupts write a checkpoint; resume continues ----
@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_before_the_first_checkpoint_writes_one_and_resume_finishes(
        tmp_path: Path, sig: int) -> None:
    run = tmp_path / "run"
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    cfg = CFG.replace(checkpoint_every=1000, eval_every=4)  # no periodic checkpoint
    with pytest.raises(KeyboardInterrupt):
        train((TASK, cfg), run, seed=2, episodes=40, progress=False,
              evaluate_fn=_signal_at_evaluation(sig))
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before
    assert (run / "checkpoint.pt").is_file() and (run / "replay.pt").is_file()
    assert load_config(run / "config.toml")[1].episodes == 40
    stopped = torch.load(run / "checkpoint.pt", weights_only=True)["episode"]
    assert 4 <= stopped < 40
    summary = train(None, resume=run, progress=False)
    assert summary["episodes"] == 40
    episodes = [int(r["episode"]) for r in _rows(run)]
    assert episodes == sorted(set(episodes)) and episodes[-1] == 40  # no duplicated rows


@pytest.mark.slow
def test_keyboard_interrupt_inside_the_loop_writes_a_checkpoint(tmp_path: Path) -> None:
    def evaluate_fn(*args: Any, **kwargs: Any) -> dict:
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train((TASK, CFG), tmp_path / "run", episodes=40, progress=False, evaluate_fn=evaluate_fn)
    assert (tmp_path / "run" / "checkpoint.pt").is_file()
    assert train(None, resume=tmp_path / "run", progress=False)["episodes"] == 40


@pytest.mark.slow
def test_sigterm_to_a_cli_training_process_checkpoints_and_exits_130(tmp_path: Path) -> None:
    cfg_file = tmp_path / "tiny.toml"
    cfg_file.write_text(config_to_toml(TASK, CFG.replace(checkpoint_every=10**6, eval_every=4)))
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mamtp.cli", "train", str(cfg_file), "--out", str(run),
         "--episodes", "1000000"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
    try:
        for _ in range(600):  # until the first evaluation row is there (at most ~60 s)
            if proc.poll() is not None or (
                    (run / "metrics.csv").is_file() and len(_rows(run)) >= 1):
                break
            time.sleep(0.1)
        assert proc.poll() is None, proc.communicate()
        assert not (run / "checkpoint.pt").exists()  # before the first checkpoint
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted" in err
    stopped = torch.load(run / "checkpoint.pt", weights_only=True)["episode"]
    summary = train(None, resume=run, episodes=stopped + 8, progress=False)
    assert summary["episodes"] == stopped + 8


def test_resume_without_a_checkpoint_names_the_missing_file(tmp_path: Path) -> None:
    (tmp_path / "config.toml").write_text(config_to_toml(TASK, CFG))
    with pytest.raises(RunError) as exc:
        train(None, resume=tmp_path, progress=False)
    msg = _one_line(exc)
    assert "checkpoint.pt is missing" in msg and "config.toml is missing" not in msg
    with pytest.raises(RunError) as exc:
        train(None, resume=tmp_path / "nothing", progress=False)
    assert "no run" in _one_line(exc)


# ---- 3. a config given with --resume must be the run's ----
@pytest.fixture(scope="module")
def short_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.mktemp("short") / "run"
    train((TASK, CFG), run, seed=1, episodes=8, progress=False)
    return run


def test_resume_refuses_a_different_config_or_task_override(short_run: Path) -> None:
    before = (short_run / "checkpoint.pt").read_bytes()
    with pytest.raises(RunError) as exc:
        train((TASK, CFG.replace(batch_size=64)), resume=short_run, episodes=16, progress=False)
    msg = _one_line(exc)
    assert "batch_size" in msg and "64" in msg and "32" in msg
    with pytest.raises(RunError) as exc:
        train((TASK.replace(relative_speed=0.9), CFG), resume=short_run, episodes=16,
              progress=False)
    assert "relative_speed" in _one_line(exc) and "0.9" in str(exc.value)
    with pytest.raises(RunError) as exc:
        train(None, resume=short_run, episodes=16, progress=False,
              task_overrides={"relative_speed": 0.8})
    assert "relative_speed" in _one_line(exc) and "0.8" in str(exc.value)
    assert (short_run / "checkpoint.pt").read_bytes() == before  # nothing written


@pytest.mark.slow
def test_resume_with_the_same_config_continues(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train((TASK, CFG), run, seed=1, episodes=8, progress=False)
    cfg_file = tmp_path / "same.toml"
    cfg_file.write_text(config_to_toml(TASK, CFG.replace(episodes=999)))  # episodes may differ
    summary = train(cfg_file, resume=run, episodes=16, progress=False,
                    task_overrides={"max_steps": 25})
    assert summary["episodes"] == 16


def test_task_overrides_apply_and_are_recorded(tmp_path: Path) -> None:
    summary = train((TASK, CFG), tmp_path / "run", episodes=4, progress=False,
                    task_overrides={"relative_speed": 0.9, "evader_path": "circle"})
    task, _ = load_config(tmp_path / "run" / "config.toml")
    assert task == TASK.replace(relative_speed=0.9, evader_path="circle")
    assert summary["episodes"] == 4
    with pytest.raises(ValueError):
        train((TASK, CFG), tmp_path / "bad", episodes=4, progress=False,
              task_overrides={"relative_speed": -1.0})


# ---- 4. exactly the episodes asked ----
@pytest.mark.slow
@pytest.mark.parametrize("episodes", [5, 13])
def test_the_run_trains_exactly_the_episodes_asked(tmp_path: Path, episodes: int) -> None:
    summary = train((TASK, CFG), tmp_path / "run", episodes=episodes, progress=False)
    rows = _rows(tmp_path / "run")
    assert summary["episodes"] == episodes == int(rows[-1]["episode"])
    assert torch.load(tmp_path / "run" / "policy.pt", weights_only=True)["episode"] == episodes


# ---- 5. replay.pt holds the filled part only, restored exactly ----
def test_replay_file_holds_only_the_filled_slots(short_run: Path) -> None:
    replay = torch.load(short_run / "replay.pt", weights_only=True)["replay"]
    size, cap = replay["size"], replay["capacity"]
    assert 0 < size < cap
    for name in ("obs", "act", "rew", "next_obs", "term"):
        t = replay[name]
        assert t.shape[0] == size
        assert t.untyped_storage().nbytes() == t.numel() * t.element_size()  # no hidden rest
    one = 2 * (3 * TASK.obs_dim * 4) + 2 * 3 * 4 + 4  # bytes of one transition
    assert (short_run / "replay.pt").stat().st_size < size * one + 20_000


def test_replay_state_round_trips_exactly_when_partial_and_wrapped() -> None:
    rng = np.random.default_rng(0)
    for added in (7, 23):  # partial, then wrapped around a 10-slot ring
        buf = ReplayBuffer(10, 2, 3)
        for _ in range(added):
            buf.add(rng.normal(size=(1, 2, 3)), rng.normal(size=(1, 2)), rng.normal(size=(1, 2)),
                    rng.normal(size=(1, 2, 3)), rng.random(1) < 0.5)
        other = ReplayBuffer(10, 2, 3)
        other.obs += 5.0  # stale contents must not survive the load
        other.load_state_dict(buf.state_dict())
        assert (other.pos, other.size, other.added) == (buf.pos, buf.size, buf.added)
        for name in ("obs", "act", "rew", "next_obs", "term"):
            assert torch.equal(getattr(other, name), getattr(buf, name))
        a = buf.sample(16, torch.Generator().manual_seed(1))
        b = other.sample(16, torch.Generator().manual_seed(1))
        assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.slow
def test_resuming_from_the_same_checkpoint_twice_gives_the_same_run(tmp_path: Path) -> None:
    first = tmp_path / "a"
    train((TASK, CFG), first, seed=5, episodes=8, progress=False)
    second = tmp_path / "b"
    second.mkdir()
    for p in first.iterdir():
        if p.is_file():
            (second / p.name).write_bytes(p.read_bytes())
    for run in (first, second):
        train(None, resume=run, episodes=20, progress=False)

    def strip(rows: list[dict[str, str]]) -> list[dict[str, str]]:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]

    assert strip(_rows(first)) == strip(_rows(second))


# ---- 6. the output folder ----
def test_out_that_is_a_file_or_not_writable_is_refused_before_any_work(tmp_path: Path) -> None:
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(RunError) as exc:
        train((TASK, CFG), f, episodes=4, progress=False)
    msg = _one_line(exc)
    assert "is a file, not a folder" in msg and "already holds" not in msg
    assert f.read_text() == "x"
    with pytest.raises(RunError) as exc:  # a folder that cannot be made: under a file
        train((TASK, CFG), f / "run", episodes=4, progress=False)
    assert "cannot be written" in _one_line(exc)


# ---- 7. learning curves ----
def _figures(monkeypatch: pytest.MonkeyPatch, metrics: Path, out: Path) -> list:
    import matplotlib.pyplot as plt
    from mamtp.training.plots import plot_curves

    figs: list = []
    real_close = plt.close
    monkeypatch.setattr(plt, "close", lambda fig=None: figs.append(fig))
    paths = plot_curves(metrics, out, title="t")
    assert [p.name for p in paths] == ["returns.png", "steps.png"] and all(
        p.is_file() for p in paths)
    for fig in figs:
        fig.canvas.draw()
    yield_figs = list(figs)
    for fig in figs:
        real_close(fig)
    return yield_figs


def _write_metrics(path: Path, episodes: list[int]) -> None:
    from mamtp.training.run import metrics_columns

    cols = metrics_columns(3)
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        for k, e in enumerate(episodes):
            w.writerow({c: 0.5 + 0.01 * k for c in cols} | {"episode": e, "leader": -1,
                                                            "mean_steps_success": 80 + k})


@pytest.mark.parametrize("episodes", [[8], [250, 500, 501, 750]])
def test_curves_show_every_point_and_a_legend_off_the_data(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, episodes: list[int]) -> None:
    _write_metrics(tmp_path / "metrics.csv", episodes)
    for fig in _figures(monkeypatch, tmp_path / "metrics.csv", tmp_path):
        lines = [ln for ax in fig.axes for ln in ax.get_lines()]
        assert lines and all(ln.get_marker() not in (None, "None", "") for ln in lines)
        for ln in lines:  # drawn against the episode column
            assert list(ln.get_xdata()) == episodes
        legend = fig.legends[0] if fig.legends else fig.axes[0].get_legend()
        labels = [t.get_text() for t in legend.get_texts()]
        assert len(labels) == len(lines)  # the twin axis' line too
        box = legend.get_window_extent()
        for ax in fig.axes:
            assert not box.overlaps(ax.get_window_extent())
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert any("success rate" in t for t in labels)


def test_plots_of_a_resumed_run_are_in_episode_order(tmp_path: Path,
                                                     monkeypatch: pytest.MonkeyPatch) -> None:
    _write_metrics(tmp_path / "metrics.csv", [8, 16, 16, 12])  # stray rows: one per episode
    figs = _figures(monkeypatch, tmp_path / "metrics.csv", tmp_path)
    assert list(figs[0].axes[0].get_lines()[0].get_xdata()) == [8, 12, 16]


# ---- 8. checkpoint paths: run folders, foreign files ----
def test_a_run_folder_loads_its_policy(short_run: Path) -> None:
    obs = np.random.default_rng(0).normal(size=(3, 3, TASK.obs_dim)).astype(np.float32)
    np.testing.assert_array_equal(load_policy(short_run, TASK)(obs),
                                  load_policy(short_run / "policy.pt", TASK)(obs))
    assert checkpoint_info(short_run)["kind"] == "policy"


@pytest.mark.parametrize("content", ["random", "text", "empty", "list", "dict", "object"])
def test_a_foreign_file_is_not_a_mamtp_checkpoint(tmp_path: Path, content: str) -> None:
    path = tmp_path / "x.pt"
    if content == "random":
        path.write_bytes(np.random.default_rng(0).bytes(4096))
    elif content == "text":
        path.write_text("hello, this is not a checkpoint\n" * 10)
    elif content == "empty":
        path.write_bytes(b"")
    elif content == "list":
        save_atomic([torch.zeros(2)], path)
    elif content == "dict":
        save_atomic({"format": "other", "weights": torch.zeros(2)}, path)
    else:
        torch.save(torch.nn.Linear(2, 2), path)  # a pickled module: not weights_only-loadable
    with pytest.raises(CheckpointError) as exc:
        load_policy(path, TASK)
    msg = _one_line(exc)
    assert msg.startswith(f"{str(path)!r} is not a mamtp checkpoint (") and msg.endswith(")")
    assert len(msg) < len(str(path)) + 120  # ours, not a clipped torch message


def test_a_missing_checkpoint_is_named(tmp_path: Path) -> None:
    with pytest.raises(CheckpointError) as exc:
        load_policy(tmp_path / "nope.pt", TASK)
    assert "nope.pt" in _one_line(exc) and "does not exist" in str(exc.value)
    (tmp_path / "empty_run").mkdir()
    with pytest.raises(CheckpointError) as exc:
        load_policy(tmp_path / "empty_run", TASK)
    assert "empty_run" in _one_line(exc) and "policy.pt" in str(exc.value)


def test_the_shipped_policy_still_loads_the_same() -> None:
    from mamtp.training.evaluate import shipped_policy_path

    obs = np.random.default_rng(4).normal(0, 0.3, (5, 3, 14)).astype(np.float32)
    task = TaskConfig(observe_rates=True)
    np.testing.assert_array_equal(load_policy(None, task)(obs),
                                  load_policy(shipped_policy_path().parent, task)(obs))


# ---- 9. the summary reports the best and the final evaluation ----
@pytest.mark.slow
def test_summary_reports_best_and_final_evaluation(tmp_path: Path) -> None:
    run = tmp_path / "run"
    train((TASK, CFG), run, seed=0, episodes=16, progress=False)
    summary = train(None, resume=run, episodes=24, progress=False)
    rows = _rows(run)
    final, best = summary["final_eval"], summary["best_eval"]
    assert final["episode"] == 24 == int(rows[-1]["episode"])
    assert final["success_rate"] == float(rows[-1]["success_rate"])
    scores = [evaluation_score({"success_rate": float(r["success_rate"]),
                                "mean_steps_success": float(r["mean_steps_success"])
                                if r["mean_steps_success"] else None}, TASK.max_steps)
              for r in rows]
    top = rows[scores.index(max(scores))]
    assert best["episode"] == int(top["episode"])
    assert best["success_rate"] == float(top["success_rate"])
    assert set(best) == set(final) == {"episode", "success_rate", "mean_steps_success"}
    import json

    assert json.loads((run / "run.json").read_text())["best_eval"] == best
    assert os.path.getsize(run / "policy_best.pt") > 0
