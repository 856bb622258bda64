"""Sweep refusals come in one line, exit 2, before the banner and before anything is written:
a file without a [sweep] table, an --out that cannot be written, a Ray address that does not
answer. And the sweep's estimate (printed before the work), its bar and its stop bound."""

from __future__ import annotations

import json
import socket
import time
import tomllib
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_sweep import TINY_SWEEP, write_sweep

from mamtp.cli import main
from mamtp.sweep.cluster import host_port, probe
from mamtp.sweep.cost import baseline_cost_s, estimate_text, pending_cost_s, unit_cost_s
from mamtp.sweep.driver import STOP_BASE_S, STOP_S_PER_MB, announce, plan, units_of, write_bound_s
from mamtp.sweep.progress import SweepBar, last_episode
from mamtp.sweep.spec import SweepError, build_sweep, load_sweep

TRAIN_CONFIG = """
[task]
max_steps = 12

[train]
episodes = 4
"""


def closed_port() -> int:
    """A port of 127.0.0.1 that nothing listens on (bound, then released)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def refused(capsys, argv: list[str]) -> str:
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err and "Traceback" not in err, err
    return err


def test_a_file_without_a_sweep_table_is_refused_and_nothing_is_created(tmp_path, capsys):
    path = tmp_path / "train.toml"
    path.write_text(TRAIN_CONFIG)
    err = refused(capsys, ["sweep", str(path), "--out", str(tmp_path / "out")])
    assert "has no [sweep] table" in err and repr(str(path)) in err
    assert not (tmp_path / "out").exists()
    with pytest.raises(SweepError, match=r"no \[sweep\] table"):
        load_sweep(path)


def test_an_unwritable_out_is_one_line_without_the_banner(tmp_path, capsys):
    unwritable = str(Path("/proc") / "x")  # the kernel's process table takes no folder
    err = refused(capsys, ["sweep", str(write_sweep(tmp_path)), "--out", unwritable])
    assert err.startswith(f"mamtp sweep: error: --out {unwritable!r} cannot be written")


def test_an_out_that_is_a_file_is_refused(tmp_path, capsys):
    (tmp_path / "file").write_text("x")
    err = refused(capsys, ["sweep", str(write_sweep(tmp_path)), "--out", str(tmp_path / "file")])
    assert "is a file, not a folder" in err and (tmp_path / "file").read_text() == "x"


@pytest.mark.parametrize("via_env", [False, True])
def test_an_address_that_does_not_answer_is_refused_at_once_leaving_nothing(tmp_path, capsys,
                                                                             monkeypatch, via_env):
    address = f"127.0.0.1:{closed_port()}"
    args = ["sweep", str(write_sweep(tmp_path)), "--out", str(tmp_path / "a" / "out")]
    if via_env:
        monkeypatch.setenv("RAY_ADDRESS", address)
    else:
        args += ["--address", address]
    t0 = time.monotonic()
    err = refused(capsys, args)
    assert time.monotonic() - t0 < 30  # Ray itself would retry for minutes
    assert err.startswith(f"mamtp sweep: error: cannot reach Ray at {address}: ")
    assert not (tmp_path / "a").exists()  # no results.jsonl, results.csv or sweep.toml


@pytest.mark.parametrize("address", ["nohost", "host:", ":6379", "host:port", "host:70000"])
def test_an_address_that_is_not_host_port_is_named(address):
    with pytest.raises(SweepError, match=f"cannot reach Ray at {address}: not HOST:PORT"):
        host_port(address)


def test_host_port_reads_ray_client_and_ipv6_addresses():
    assert host_port("ray://10.0.0.2:10001") == ("10.0.0.2", 10001)
    assert host_port("[::1]:6379") == ("::1", 6379)


def test_a_listening_port_passes_the_probe():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        probe(f"127.0.0.1:{s.getsockname()[1]}")  # no exception


# ---- the estimate, before the work ----
def _done_row(cell: str, seed: int) -> dict:
    return {"cell": cell, "seed": seed, "series": None, "status": "done", "fields": {},
            "wall_s": 1.0, "error": None, "eval": {}, "eval_best": {}, "snapshots": {},
            "baselines": {}, "train": {}}


def test_the_estimate_counts_the_pending_units_and_their_cells_baselines(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    cells = {c.id: c for c in sweep.cells}
    by_hand = (sum(unit_cost_s(sweep, cells[c]) for c in cells for _ in (0, 1))
               + sum(baseline_cost_s(sweep, cells[c]) for c in cells))
    _, _, _, todo = plan(sweep, tmp_path / "out")
    assert pending_cost_s(sweep, [cells[u.cell] for u in todo]) == pytest.approx(by_hand)
    line = announce(sweep, todo, 2, None)
    assert line.endswith(f"4 to run, {estimate_text(by_hand, 2, None)}")
    assert "core-" in line and "on 2 workers" in line
    # two units finished: the rest, and only the baselines of the cell still running
    (tmp_path / "out" / "results.jsonl").write_text(
        "".join(json.dumps(_done_row("relative_speed=0.8", s)) + "\n" for s in (0, 1)))
    _, _, _, todo = plan(sweep, tmp_path / "out")
    rest = cells["relative_speed=1.0"]
    assert [(u.cell, u.seed) for u in todo] == [("relative_speed=1.0", 0), ("relative_speed=1.0", 1)]
    assert pending_cost_s(sweep, [rest, rest]) == pytest.approx(
        2 * unit_cost_s(sweep, rest) + baseline_cost_s(sweep, rest))
    assert announce(sweep, todo, 4, "10.0.0.1:6379").endswith("on the cluster")


@pytest.mark.parametrize(("cost", "workers", "text"), [
    (30.0, 2, "estimated under 1 core-minute, under 1 minute on 2 workers"),
    (7200.0, 2, "estimated 2.0 core-hours, about 1.0 hours on 2 workers"),
    (5400.0, 3, "estimated 1.5 core-hours, about 30 minutes on 3 workers"),
    (7200.0, 1, "estimated 2.0 core-hours, about 2.0 hours on 1 workers"),
])
def test_estimate_text_by_hand(cost, workers, text):
    assert estimate_text(cost, workers, None) == text


# ---- the bar: the estimated work done, moving within a unit ----
def test_the_bar_moves_with_the_episodes_of_a_running_unit(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    bar = SweepBar(sweep, set(), enabled=False)
    keys = [(c.id, s) for c, s in sweep.units()]
    assert bar.work_done() == 0 and bar.words() == "0/16 episodes, 0/4 units"
    bar.show({keys[0]: {"episode": 2}})
    half = bar.train_s[keys[0]] / 2
    assert bar.work_done() == pytest.approx(half, abs=0.1) and bar.bar.n == bar.work_done()
    assert bar.words() == "2/16 episodes, 0/4 units"
    bar.show({keys[0]: {"episode": 4, "trained": True}})
    assert bar.words() == "4/16 episodes, 0/4 units, 1 evaluating"
    bar.done.add(keys[0])
    bar.show()
    assert bar.work_done() == pytest.approx(bar.total_s[keys[0]], abs=0.1)
    assert bar.words() == "4/16 episodes, 1/4 units"
    bar.done.update(keys)
    bar.show({})
    assert bar.bar.n == pytest.approx(bar.bar.total, abs=0.2)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(0, 10), min_size=4, max_size=4))
def test_the_bar_never_goes_back_as_episodes_rise(steps):
    sweep = build_sweep(tomllib.loads(TINY_SWEEP))  # from text: hypothesis shares no tmp_path
    bar = SweepBar(sweep, set(), enabled=False)
    keys = [(c.id, s) for c, s in sweep.units()]
    episode, before = dict.fromkeys(keys, 0), -1.0
    for key, step in zip(keys, steps, strict=True):
        episode[key] += step
        bar.show({k: {"episode": e} for k, e in episode.items()})
        assert bar.work_done() >= before
        before = bar.work_done()
    assert bar.work_done() <= sum(bar.train_s.values()) + 0.1


def test_last_episode_reads_the_last_metrics_row(tmp_path):
    path = tmp_path / "metrics.csv"
    assert last_episode(path) == 0
    path.write_text("episode,env_steps\n")
    assert last_episode(path) == 0
    path.write_text("episode,env_steps\n4,96\n8,192\n")
    assert last_episode(path) == 8


# ---- a stop: how long the driver waits for the checkpoints ----
def test_the_stop_bound_grows_with_what_the_units_write(tmp_path):
    sweep = load_sweep(write_sweep(tmp_path))
    units = units_of(sweep, tmp_path)
    replay = 300 * 3 * 400  # replay_size x pursuers x bytes per pursuer and step (estimated)
    assert write_bound_s(units[:1], {}) == pytest.approx(STOP_BASE_S + STOP_S_PER_MB * replay / 1e6)
    measured = {(units[0].cell, units[0].seed): {"bytes": 500_000_000}}
    assert write_bound_s(units[:1], measured) == pytest.approx(STOP_BASE_S + 500 * STOP_S_PER_MB)
    assert write_bound_s(units, measured) > write_bound_s(units[:1], measured)
    assert write_bound_s([], {}) == STOP_BASE_S


# ---- a unit's reports to the driver's monitor (no Ray: a recording monitor) ----
class _Recorder:
    """Stands in for the monitor actor's handle: ``report.remote`` records each call."""

    def __init__(self) -> None:
        self.calls: list[tuple[tuple[str, int], dict]] = []
        self.report = self

    def remote(self, key, **fields):
        self.calls.append((key, fields))
        return fields


@pytest.mark.parametrize("writes_checkpoint", [True, False])
def test_a_unit_reports_its_start_its_episodes_and_whether_its_stop_left_a_checkpoint(
        tmp_path, monkeypatch, writes_checkpoint):
    import ray

    from mamtp.sweep.progress import Reporting

    monkeypatch.setattr(ray, "get", lambda refs, **_: refs)
    (unit,) = units_of(load_sweep(write_sweep(tmp_path)), tmp_path / "out")[:1]

    def trains_then_is_stopped(units):
        units[0].run_dir.mkdir(parents=True)
        (units[0].run_dir / "metrics.csv").write_text("episode,env_steps\n2,48\n")
        time.sleep(0.5)  # the poller reads it meanwhile
        if writes_checkpoint:  # what the trainer does on a stop, before it re-raises
            for name in ("replay.pt", "checkpoint.pt"):
                (units[0].run_dir / name).write_bytes(b"x" * 1000)
        raise KeyboardInterrupt

    monitor = _Recorder()
    with pytest.raises(KeyboardInterrupt):
        Reporting(trains_then_is_stopped, monitor, poll_s=0.05)([unit])
    key = (unit.cell, unit.seed)
    assert all(k == key for k, _ in monitor.calls)
    assert monitor.calls[0][1] == {"started": True, "episode": 0, "trained": False, "bytes": 0}
    assert any(f.get("episode") == 2 for _, f in monitor.calls[1:-1])
    assert monitor.calls[-1][1] == {"stopped": writes_checkpoint, "episode": 2, "trained": False,
                                    "bytes": 2000 if writes_checkpoint else 0}
