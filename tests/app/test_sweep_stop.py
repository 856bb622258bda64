"""A stopped sweep loses no unit: SIGTERM to the driver while its units write large replays
through an artificially slowed writer (far past the old fixed 20 s grace) leaves every running
unit a checkpoint, counts running units apart from queued ones, and a second signal stops at
once. Also: the bar moves within a unit, and a local sweep ignores a stray cluster file.

Every Ray here runs in a loopback-only network namespace (loopback.py) started by the test;
whatever is left in that namespace is killed by the test at the end."""

from __future__ import annotations

import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
from loopback import in_loopback_netns, needs_netns
from mamtp.training.checkpoint import read_training
from test_sweep import ONE_CELL_2D_SWEEP, TINY_SWEEP, _netns_of, kill_namespace, write_sweep

SLOW_WRITER = """
import sys, time
from mamtp.sweep.driver import run_sweep
from mamtp.sweep.spec import load_sweep
from mamtp.sweep.unit import run_cell

SLOW_S = float(sys.argv[3])

def slow_writer(units):
    import torch
    save = torch.save

    def slow_save(obj, f, *args, **kwargs):  # a training checkpoint or replay: slowly
        if isinstance(obj, dict) and obj.get("kind") == "train":
            time.sleep(SLOW_S)
        return save(obj, f, *args, **kwargs)

    torch.save = slow_save
    return run_cell(units)

sweep = load_sweep(sys.argv[1], overrides=["sweep.side_by_side=false"])
try:
    run_sweep(sweep, sys.argv[2], workers=2, progress=False, task_fn=slow_writer)
except KeyboardInterrupt:
    sys.exit(130)
"""

STOP_SWEEP = ONE_CELL_2D_SWEEP.replace(
    "seeds = [0, 1]", "seeds = [0, 1, 2]").replace("episodes = 4", "episodes = 5000").replace(
    "replay_size = 300", "replay_size = 20000").replace("checkpoint_every = 2",
                                                        "checkpoint_every = 100000")
LINE = re.compile(r"sweep: interrupted; (.*?)(\d+) running unit\(s\), (\d+) checkpointed, "
                  r"resumable with the same command")


def _stop_driver(tmp_path: Path, slow_s: float, signals: int) -> tuple[str, float, Path]:
    """Start the slowed sweep, SIGTERM its driver (``signals`` times, 3 s apart) once two units
    train; its stderr, the seconds from the first signal to its exit and the cell's folder."""
    script, out = tmp_path / "slow.py", tmp_path / "out"
    script.write_text(SLOW_WRITER)
    cmd = [sys.executable, str(script), str(write_sweep(tmp_path, STOP_SWEEP)), str(out), str(slow_s)]
    driver = subprocess.Popen(in_loopback_netns(cmd), stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True, start_new_session=True)
    cell, ns = out / "runs" / "relative_speed=0.8", None
    try:
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and len(list(cell.glob("seed*/metrics.csv"))) < 2:
            ns = ns or _netns_of(driver.pid)
            time.sleep(0.2)
        assert len(list(cell.glob("seed*/metrics.csv"))) == 2, "two units never trained"
        time.sleep(1.0)
        t0 = time.monotonic()
        for k in range(signals):
            driver.send_signal(signal.SIGTERM)
            if k + 1 < signals:
                time.sleep(3.0)
        _, err = driver.communicate(timeout=400)
        return err, time.monotonic() - t0, cell
    finally:
        ns = ns or _netns_of(driver.pid)
        if driver.poll() is None:
            driver.kill()
        if ns is not None:
            kill_namespace(ns)


@needs_netns
@pytest.mark.slow
def test_sigterm_waits_for_every_running_unit_to_write_its_large_checkpoint(tmp_path):
    slow_s = 15.0  # per file: 30 s a checkpoint, past the old fixed 20 s grace
    err, stop_s, cell = _stop_driver(tmp_path, slow_s, signals=1)
    match = LINE.search(err)
    assert match, err[-1500:]
    assert match.groups() == ("", "2", "2"), match.group(0)  # the queued third unit not counted
    assert stop_s >= 2 * slow_s  # it waited for the writes
    started = sorted(d.name for d in cell.iterdir() if (d / "config.toml").is_file())
    assert started == ["seed0", "seed1"]
    for name in started:  # each resumes from where it stopped: nothing trained is lost
        run = cell / name
        episode = read_training(run)["episode"]
        evaluated = [int(r.split(",")[0]) for r in (run / "metrics.csv").read_text().split()[1:]]
        assert episode >= max(evaluated) > 0
    assert not (cell / "seed2" / "checkpoint.pt").exists()


@needs_netns
@pytest.mark.slow
def test_a_second_signal_stops_at_once(tmp_path):
    err, stop_s, _ = _stop_driver(tmp_path, slow_s=200.0, signals=2)
    match = LINE.search(err)
    assert match, err[-1500:]
    assert match.groups() == ("stopped at once by a second signal; ", "2", "0"), match.group(0)
    assert stop_s < 90  # not the 400 s the slowed writes would take


PROGRESS = """
import sys, time
from mamtp.sweep.driver import run_sweep
from mamtp.sweep.spec import load_sweep

def trains_slowly(units):
    (unit,) = units
    unit.run_dir.mkdir(parents=True, exist_ok=True)
    for episode in range(1, 5):
        time.sleep(3.0)
        rows = "".join(f"{e},0\\n" for e in range(1, episode + 1))
        (unit.run_dir / "metrics.csv").write_text("episode,env_steps\\n" + rows)
    time.sleep(3.0)
    return [{"cell": unit.cell, "seed": unit.seed, "series": None, "status": "done",
             "fields": unit.fields, "wall_s": 15.0, "error": None, "eval": {}, "eval_best": {},
             "snapshots": {}, "baselines": {}, "train": {}}]

sweep = load_sweep(sys.argv[1], seeds=[0])
run_sweep(sweep, sys.argv[2], workers=1, progress=True, task_fn=trains_slowly)
"""


@needs_netns
@pytest.mark.slow
def test_the_bar_counts_episodes_before_the_first_unit_finishes(tmp_path):
    text = TINY_SWEEP.replace('"task.relative_speed" = [0.8, 1.0]', '"task.relative_speed" = [0.8]'
                              ).replace('baselines = ["pursuit", "pn"]', "baselines = []")
    script = tmp_path / "progress.py"
    script.write_text(PROGRESS)
    proc = subprocess.run(in_loopback_netns([sys.executable, str(script),
                                             str(write_sweep(tmp_path, text)), str(tmp_path / "out")]),
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-800:]
    shown = re.findall(r"(\d+)%\|[^|]*\| \[[^,\]]*, (\d)/4 episodes, (\d)/1 units",
                       proc.stderr)
    during = [(int(p), int(e)) for p, e, u in shown if u == "0"]
    assert any(e >= 1 for _, e in during), proc.stderr[-800:]  # it moved inside the unit
    assert [p for p, _ in during] == sorted(p for p, _ in during)  # and never went back
    assert shown[-1][1:] == ("4", "1") and shown[-1][0] == "100"


STRAY = """
import sys, ray
from mamtp.sweep.cluster import start_ray
assert start_ray(1, None) is True
print(ray.get_runtime_context().gcs_address)
ray.shutdown()
"""


@needs_netns
@pytest.mark.slow
def test_a_local_sweep_ignores_a_stray_cluster_file(tmp_path):
    """A leftover ``ray_current_cluster`` (from an earlier ``ray start``) in Ray's temp folder:
    a plain ``ray.init()`` would join that address; the sweep's local Ray does not."""
    ray_tmp = Path(tempfile.mkdtemp(prefix="ray", dir="/tmp"))  # short: Ray's socket paths
    try:
        (ray_tmp / "ray").mkdir()
        (ray_tmp / "ray" / "ray_current_cluster").write_text("127.0.0.1:1")
        script = tmp_path / "stray.py"
        script.write_text(STRAY)
        env_cmd = ["env", "-u", "RAY_ADDRESS", f"RAY_TMPDIR={ray_tmp}", f"TMPDIR={ray_tmp}",
                   sys.executable, str(script)]
        proc = subprocess.run(in_loopback_netns(env_cmd), capture_output=True, text=True, timeout=180)
        assert proc.returncode == 0, proc.stderr[-800:]
        address = proc.stdout.split()[-1]
        assert address.startswith("127.0.0.1:") and address != "127.0.0.1:1"
        assert (ray_tmp / "ray" / "ray_current_cluster").read_text() == "127.0.0.1:1"
    finally:
        shutil.rmtree(ray_tmp, ignore_errors=True)


def test_a_ray_task_hears_ray_cancel_even_when_started_with_sigint_ignored():
    """``ray.cancel(force=False)`` simulates a SIGINT in the task's main thread
    (``_thread.interrupt_main``); a driver started from a background job of a script ignores
    SIGINT, and so would its tasks. The task listens again: the simulated signal raises
    ``KeyboardInterrupt`` in the unit (where the training turns it into a checkpointed stop)."""
    import _thread

    from mamtp.sweep.driver import _task

    def unit_that_gets_cancelled(units):
        _thread.interrupt_main()  # what ray.cancel does to a running task
        for _ in range(1000):
            time.sleep(0.001)
        return ["never cancelled"]

    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        _thread.interrupt_main()  # ignored: nothing happens
        time.sleep(0.01)
        with pytest.raises(KeyboardInterrupt):
            _task(unit_that_gets_cancelled, [])
    finally:
        signal.signal(signal.SIGINT, old)
