"""Sweeps on Ray: the file's validation, a smoke sweep through the command, a cluster at an
address, a worker that dies, a driver that is killed, and a rerun that trains nothing again.

Every Ray here runs on 127.0.0.1 and is started and stopped by the test itself.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path

import pytest
from loopback import in_loopback_netns, needs_netns

from mamtp.cli import main
from mamtp.sweep.records import read_rows
from mamtp.sweep.spec import SweepError, build_sweep, load_sweep

TINY_SWEEP = """
[sweep]
name = "tiny"
seeds = [0, 1]
evaluate = ["2d", "3d"]
episodes_2d = 3
episodes_3d = 1
sensors = "ideal"
baselines = ["pursuit", "pn"]

[task]
max_steps = 12

[train]
episodes = 4
batch_size = 32
replay_size = 300
hidden = [16]
num_envs = 2
warmup_steps = 16
eval_every = 4
eval_episodes = 2
checkpoint_every = 2

[grid]
"task.relative_speed" = [0.8, 1.0]
"""
# one cell (relative speed 0.8), evaluated in 2D only
ONE_CELL_2D_SWEEP = TINY_SWEEP.replace('evaluate = ["2d", "3d"]', 'evaluate = ["2d"]').replace(
    '"task.relative_speed" = [0.8, 1.0]', '"task.relative_speed" = [0.8]')


def write_sweep(tmp_path: Path, text: str = TINY_SWEEP) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text(text)
    return path


# ---- the sweep file: validated before anything runs ----
def test_grid_and_cells_expand_to_readable_cells():
    raw = tomllib.loads(TINY_SWEEP + '\n[[cells]]\n"task.n_pursuers" = 4\n"task.n_evaders" = 4\n')
    sweep = build_sweep(raw)
    assert [c.id for c in sweep.cells] == ["relative_speed=0.8", "relative_speed=1.0",
                                           "n_pursuers=4,n_evaders=4"]
    assert sweep.cells[2].task.n_pursuers == 4 and sweep.cells[2].task.max_steps == 12
    assert sweep.cells[1].task.relative_speed == 1.0 and sweep.cells[1].train.episodes == 4
    assert len(sweep.units()) == 6


@pytest.mark.parametrize(("edit", "needle"), [
    (('"task.relative_speed" = [0.8, 1.0]', '"task.nonsense" = [1]'), "unknown task field 'nonsense'"),
    (('"task.relative_speed" = [0.8, 1.0]', '"train.bogus" = [1]'), "unknown train field 'bogus'"),
    (('"task.relative_speed" = [0.8, 1.0]', '"task.relative_speed" = []'), "a non-empty list"),
    (('"task.relative_speed" = [0.8, 1.0]', '"task.relative_speed" = 0.8'), "a list of values"),
    (('"task.relative_speed" = [0.8, 1.0]', '"task.relative_speed" = [0.8, 9.0]'),
     "relative_speed=9.0 is not allowed"),
    (("seeds = [0, 1]", "seeds = [0, -1]"), "distinct non-negative integers"),
    (("seeds = [0, 1]", 'seeds = ["a"]'), "seeds"),
    (('evaluate = ["2d", "3d"]', 'evaluate = ["2d", "4d"]'), "a list of 2d, 3d"),
    (('baselines = ["pursuit", "pn"]', 'baselines = ["greedy"]'), "a list of pursuit, pn"),
    (("episodes_2d = 3", "episodes_2d = 0"), "episodes_2d=0"),
    (("episodes_2d = 3", "episodes_2d = 2.5"), "episodes_2d"),
    (('sensors = "ideal"', 'sensors = "perfect"'), "one of ideal, rtk, degraded"),
    (('sensors = "ideal"', 'sensors = "ideal"\nsafety = "cfb"'), "one of off, cbf, cbf100"),
    (("max_steps = 12", "max_stepz = 12"), "unknown task field"),
])
def test_a_bad_sweep_file_is_one_line_and_exit_2(tmp_path, capsys, edit, needle):
    old, new = edit
    assert old in TINY_SWEEP
    path = write_sweep(tmp_path, TINY_SWEEP.replace(old, new))
    code = main(["sweep", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and needle in err and "\n" not in err and "Traceback" not in err
    assert not (tmp_path / "out" / "results.jsonl").exists()  # nothing ran


@pytest.mark.parametrize(("args", "needle"), [
    (["--seeds", "0,x"], "comma-separated non-negative integers"),
    (["--seeds", "-1"], "comma-separated non-negative integers"),
    (["--set", "relative_speed=0.9"], "must be sweep.KEY=VALUE"),
    (["--set", "task.max_steps=-1"], "max_steps=-1"),
    (["--set", "task.relative_speed=0.9"], "the grid sets task.relative_speed"),
])
def test_bad_seeds_and_overrides_are_refused(tmp_path, capsys, args, needle):
    code = main(["sweep", str(write_sweep(tmp_path)), "--out", str(tmp_path / "out"), *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and needle in err and "\n" not in err


def test_seeds_and_set_override_the_file(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path), seeds=[5, 6, 7], overrides=["train.episodes=6",
                                                                        "sweep.episodes_2d=9"])
    assert sweep.settings.seeds == (5, 6, 7) and sweep.settings.episodes_2d == 9
    assert all(c.train.episodes == 6 for c in sweep.cells)


def test_the_evaluation_seed_must_not_be_the_one_that_picks_the_best_policy():
    raw = tomllib.loads(TINY_SWEEP)
    raw["train"]["eval_seed"] = 0
    with pytest.raises(SweepError, match="must differ from train.eval_seed"):
        build_sweep(raw)


# ---- running: every Ray here in a loopback-only network namespace (loopback.py) ----


def kill_namespace(ns_inode: str | None) -> None:
    """SIGKILL every process in the private network namespace ``ns_inode``; never this test's
    own namespace (that would kill everything on the machine)."""
    assert ns_inode is not None and ns_inode != os.readlink(PROC / "self" / "ns" / "net"), \
        "the driver never entered a namespace of its own"
    for proc in PROC.iterdir():
        if not proc.name.isdigit():
            continue
        try:
            if os.readlink(proc / "ns" / "net") == ns_inode:
                os.kill(int(proc.name), signal.SIGKILL)
        except OSError:
            continue


def run_isolated(args: list[str], timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run(in_loopback_netns(args), capture_output=True, text=True, timeout=timeout)


def _rows(out: Path) -> dict[tuple[str, int], dict]:
    return {(r["cell"], r["seed"]): r for r in read_rows(out / "results.jsonl")}


SWEEP_CMD = [sys.executable, "-m", "mamtp.cli", "sweep"]
PROC = Path("/proc")  # the kernel's process table


@needs_netns
@pytest.mark.slow
@pytest.mark.mujoco
def test_a_smoke_sweep_writes_rows_fields_and_files_then_a_rerun_trains_nothing(tmp_path, capsys):
    out = tmp_path / "out"
    proc = run_isolated([*SWEEP_CMD, str(write_sweep(tmp_path)), "--out", str(out), "--workers", "2"])
    assert proc.returncode == 0, proc.stderr[-800:]
    rows = _rows(out)
    assert set(rows) == {(f"relative_speed={v}", s) for v in (0.8, 1.0) for s in (0, 1)}
    for (cell, seed), row in rows.items():
        assert row["status"] == "done" and row["error"] is None and row["wall_s"] > 0
        assert row["fields"] == {"task.relative_speed": float(cell.split("=")[1])}
        for key in ("eval", "eval_best"):
            assert set(row[key]) == {"2d", "3d"}
            assert row[key]["2d"]["episodes"] == 3 and row[key]["3d"]["episodes"] == 1
            assert row[key]["3d"]["sensors"] == "ideal" and row[key]["2d"]["seed"] == 0
            assert row[key]["3d"]["safety"] == "cbf100"  # the default, named in the 3D row
        assert set(row["baselines"]) == {"pursuit", "pn"}
        assert row["baselines"]["pn"]["2d"]["task"]["observe_rates"] is True
        run = out / "runs" / cell / f"seed{seed}"
        assert (run / "policy.pt").is_file() and (run / "metrics.csv").is_file()
        # the row names its policy relative to the sweep folder, which stays portable
        assert row["eval"]["2d"]["checkpoint"] == f"runs/{cell}/seed{seed}/policy.pt"
        assert row["eval_best"]["3d"]["policy"] == f"checkpoint runs/{cell}/seed{seed}/policy_best.pt"
        assert any((run / "tensorboard").iterdir())  # the curves, for TensorBoard
    # the baselines are the same episodes for every seed of a cell
    assert rows[("relative_speed=0.8", 0)]["baselines"] == rows[("relative_speed=0.8", 1)]["baselines"]
    for name in ("results.csv", "summary.md", "sweep.toml"):
        assert (out / name).is_file()
    assert "eval.3d.success_rate" in (out / "results.csv").read_text().splitlines()[0]
    assert "relative_speed=1.0" in (out / "summary.md").read_text()
    # a rerun: nothing is trained again (and no Ray is even started)
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/policy.pt")}
    assert main(["sweep", str(write_sweep(tmp_path)), "--out", str(out)]) == 0
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/*/policy.pt")} == stamps
    assert _rows(out) == rows
    # a changed cell is refused before anything runs
    capsys.readouterr()
    changed = TINY_SWEEP.replace("max_steps = 12", "max_steps = 13")
    assert main(["sweep", str(write_sweep(tmp_path, changed)), "--out", str(out)]) == 2
    assert "holds a sweep whose cells differ" in capsys.readouterr().err


HEAD = """
import sys, time, ray
ray.init(num_cpus=2, include_dashboard=False, _temp_dir=sys.argv[2])
open(sys.argv[1] + ".tmp", "w").write(ray.get_runtime_context().gcs_address)
__import__("os").replace(sys.argv[1] + ".tmp", sys.argv[1])
time.sleep(3600)
"""


@needs_netns
@pytest.mark.slow
def test_the_same_sweep_runs_on_a_cluster_at_an_address(tmp_path):
    """A Ray head started by the test (on 127.0.0.1, the only address of its namespace); the
    sweep joins it with --address, then the test stops the head."""
    text = TINY_SWEEP.replace('evaluate = ["2d", "3d"]', 'evaluate = ["2d"]')
    out, head = tmp_path / "out", tmp_path / "head.py"
    head.write_text(HEAD)
    ray_tmp = tempfile.mkdtemp(prefix="ray", dir="/tmp")  # short: Ray's socket paths
    script = (f"{sys.executable} {head} {tmp_path / 'address'} {ray_tmp} "
              f"> {tmp_path / 'head.log'} 2>&1 & HEAD=$!; "
              f"while [ ! -f {tmp_path / 'address'} ]; do sleep 0.2; done; "
              f"{' '.join(SWEEP_CMD)} {write_sweep(tmp_path, text)} --out {out} --seeds 0 "
              f"--address $(cat {tmp_path / 'address'}); rc=$?; kill $HEAD; wait $HEAD; exit $rc")
    proc = run_isolated(["sh", "-c", script])
    shutil.rmtree(ray_tmp, ignore_errors=True)
    assert proc.returncode == 0, proc.stderr[-800:]
    assert (tmp_path / "address").read_text().startswith("127.0.0.1:")
    rows = _rows(out)
    assert len(rows) == 2 and all(r["status"] == "done" for r in rows.values())
    assert all((out / "runs" / c / "seed0" / "policy.pt").is_file() for c, _ in rows)


DIES_ONCE = """
import json, os, signal, sys
from pathlib import Path
from mamtp.sweep.driver import run_sweep
from mamtp.sweep.spec import load_sweep
from mamtp.sweep.unit import run_cell

marker = Path(sys.argv[2])

def dies_once(units):
    if units[0].seed == 0 and not marker.exists():
        marker.write_text("")
        os.kill(os.getpid(), signal.SIGKILL)  # the worker process dies mid-unit
    return run_cell(units)

sweep = load_sweep(sys.argv[1], overrides=["sweep.side_by_side=false"])
rows = run_sweep(sweep, sys.argv[3], workers=2, progress=False, task_fn=dies_once)
print(json.dumps([r["status"] for r in rows]))
"""


@needs_netns
@pytest.mark.slow
def test_a_worker_that_dies_has_its_unit_retried(tmp_path):
    text = ONE_CELL_2D_SWEEP
    script = tmp_path / "dies_once.py"
    script.write_text(DIES_ONCE)
    proc = run_isolated([sys.executable, str(script), str(write_sweep(tmp_path, text)),
                         str(tmp_path / "died"), str(tmp_path / "out")])
    assert proc.returncode == 0, proc.stderr[-800:]
    assert (tmp_path / "died").exists() and json.loads(proc.stdout.splitlines()[-1]) == ["done", "done"]


@needs_netns
@pytest.mark.slow
def test_a_killed_driver_loses_no_finished_unit_and_a_rerun_completes_the_rest(tmp_path):
    text = TINY_SWEEP.replace('evaluate = ["2d", "3d"]', 'evaluate = ["2d"]').replace(
        "seeds = [0, 1]", "seeds = [0, 1, 2]").replace("episodes = 4", "episodes = 40")
    path, out = write_sweep(tmp_path, text), tmp_path / "out"
    cmd = [*SWEEP_CMD, str(path), "--out", str(out), "--workers", "1"]
    driver = subprocess.Popen(in_loopback_netns(cmd), stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.monotonic() + 300
    ns = None
    while time.monotonic() < deadline and not read_rows(out / "results.jsonl"):
        ns = ns or _netns_of(driver.pid)
        time.sleep(0.5)
    ns = ns or _netns_of(driver.pid)
    if ns is None:
        driver.kill()
    kill_namespace(ns)  # the driver and everything of its Ray, at once
    driver.wait(timeout=60)
    first = _rows(out)
    assert 1 <= len(first) < 6 and all(r["status"] == "done" for r in first.values())
    stamps = {k: (out / "runs" / k[0] / f"seed{k[1]}" / "policy.pt").stat().st_mtime_ns
              for k in first}
    proc = run_isolated(cmd)
    assert proc.returncode == 0, proc.stderr[-800:]
    rows = _rows(out)
    assert len(rows) == 6 and all(r["status"] == "done" for r in rows.values())
    for key, stamp in stamps.items():  # finished units were not trained again
        assert (out / "runs" / key[0] / f"seed{key[1]}" / "policy.pt").stat().st_mtime_ns == stamp
        assert rows[key] == first[key]


def _netns_of(pid: int) -> str | None:
    """The network namespace of process ``pid`` once it has one of its own (``unshare`` has
    entered it), else None."""
    try:
        ns = os.readlink(PROC / str(pid) / "ns" / "net")
    except OSError:
        return None
    return None if ns == os.readlink(PROC / "self" / "ns" / "net") else ns


@needs_netns
@pytest.mark.slow
def test_sigterm_to_the_driver_keeps_finished_rows_and_leaves_the_running_unit_resumable(tmp_path):
    text = ONE_CELL_2D_SWEEP.replace(
        "episodes = 4", "episodes = 150").replace("checkpoint_every = 2", "checkpoint_every = 1000")
    path, out = write_sweep(tmp_path, text), tmp_path / "out"
    cmd = [*SWEEP_CMD, str(path), "--out", str(out), "--workers", "1"]
    driver = subprocess.Popen(in_loopback_netns(cmd), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    running = out / "runs" / "relative_speed=0.8"
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and not list(running.glob("seed*/metrics.csv")):
        time.sleep(0.2)
    time.sleep(2.0)  # inside the first unit's training, before its first checkpoint
    driver.send_signal(signal.SIGTERM)
    _, err = driver.communicate(timeout=120)
    assert driver.returncode == 130 and "interrupted" in err
    interrupted = [d for d in running.iterdir() if (d / "config.toml").is_file()]
    assert interrupted and all((d / "checkpoint.pt").is_file() for d in interrupted)
    proc = run_isolated(cmd)
    assert proc.returncode == 0, proc.stderr[-800:]
    rows = _rows(out)
    assert len(rows) == 2 and all(r["status"] == "done" for r in rows.values())
    assert all(r["train"]["episodes"] == 150 for r in rows.values())


def test_the_seeds_of_a_cell_share_a_task_side_by_side_unless_turned_off(tmp_path):
    from mamtp.sweep.driver import groups_of, units_of

    sweep = load_sweep(write_sweep(tmp_path))
    together = groups_of(units_of(sweep, tmp_path), sweep.settings.side_by_side)
    assert [[(u.cell, u.seed) for u in g] for g in together] == [
        [("relative_speed=0.8", 0), ("relative_speed=0.8", 1)],
        [("relative_speed=1.0", 0), ("relative_speed=1.0", 1)]]
    alone = groups_of(units_of(sweep, tmp_path), False)
    assert [len(g) for g in alone] == [1, 1, 1, 1]
