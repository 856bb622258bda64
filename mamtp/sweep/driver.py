"""Run a sweep's units on Ray: on this machine (a local Ray on 127.0.0.1, no dashboard) or on a
running cluster (``address``). Ray schedules; this module only submits units, collects their
rows as they finish, and keeps the sweep folder's files up to date.

Faults: a worker that dies (killed, out of memory) has its unit retried by Ray up to
``RETRIES`` times, then the unit is recorded ``failed`` with the error and the sweep goes on.
SIGINT / SIGTERM to the driver cancels the units: each running one writes its checkpoint and
says so (through :mod:`mamtp.sweep.progress`'s monitor); the driver waits for every one of
them, up to a bound that grows with the size of what they write, and a second signal stops
at once. Every finished row is kept; the same command then resumes.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w

from mamtp.sweep.cluster import WORKER_ENV, start_ray  # noqa: F401  (re-exported)
from mamtp.sweep.cost import estimate_text, pending_cost_s
from mamtp.sweep.progress import POLL_S, Key, Monitor, Reporting, SweepBar
from mamtp.sweep.records import latest, read_rows, write_outputs
from mamtp.sweep.spec import SWEEP_TABLE, Sweep, SweepError, changed_cells
from mamtp.sweep.unit import Unit, run_cell, store_returned_files
from mamtp.training.learners import missing_for
from mamtp.training.ppo import PPO_TABLE
from mamtp_mj.files import check_output_dir, write_text_atomic

RETRIES = 2  # Ray retries of a unit whose worker died, before it is recorded failed
STOP_BASE_S = 120.0  # s a stopped unit may take to finish its step (an evaluation in it)
STOP_S_PER_MB = 1.0  # s per MB of checkpoint to write, on top (generous: a loaded machine)
REPLAY_BYTES_PER_PURSUER_STEP = 400  # a replay's bytes per stored step and pursuer, before
# the unit has written a checkpoint to measure (3v3: about 240 bytes per pursuer and step)


def units_of(sweep: Sweep, out: str | Path) -> list[Unit]:
    """The sweep's units as plain data, cell by cell (each with its cell's baselines)."""
    settings = SWEEP_TABLE.to_dict(sweep.settings)
    units = []
    for cell, seed in sweep.units():
        own = settings if cell.baselines is None else {**settings,
                                                       "baselines": [b.value for b in cell.baselines]}
        units.append(Unit(cell.id, seed, cell.fields, cell.task.to_dict(), cell.train.to_dict(), own,
                          str(Path(out).resolve()), cell.series, cell.learner.value,
                          PPO_TABLE.to_dict(cell.ppo)))
    return units


def prepare_folder(sweep: Sweep, out: str | Path) -> Path:
    """Check ``out`` can be written and does not hold another sweep whose cells differ; write
    ``sweep.toml`` (the resolved sweep)."""
    out = check_output_dir(out, "--out")
    check_folder(sweep, out)
    write_text_atomic(out / "sweep.toml", tomli_w.dumps(_toml_safe(sweep.to_dict())))
    return out


def check_folder(sweep: Sweep, out: Path) -> None:
    """Refuse a folder ``out`` whose ``sweep.toml`` holds a sweep whose cells differ."""
    resolved = out / "sweep.toml"
    if resolved.is_file():
        changes = changed_cells(tomllib.loads(resolved.read_text()), sweep)
        if changes:
            raise SweepError(f"--out {str(out)!r} holds a sweep whose cells differ ({changes[0]}"
                             f"{f', and {len(changes) - 1} more' if len(changes) > 1 else ''}); "
                             "choose another --out, or keep the existing cells (adding cells or "
                             "seeds is allowed)")


def _toml_safe(value: Any) -> Any:
    """TOML has no null: drop None values (they are the defaults' "none")."""
    if isinstance(value, dict):
        return {k: _toml_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_toml_safe(v) for v in value]
    return value


def groups_of(units: list[Unit], side_by_side: bool) -> list[list[Unit]]:
    """What each Ray task runs: the unfinished seeds of one cell together (side by side), or
    one unit each."""
    if not side_by_side:
        return [[u] for u in units]
    cells: dict[str, list[Unit]] = {}
    for unit in units:
        cells.setdefault(unit.cell, []).append(unit)
    return list(cells.values())


def _failed_row(unit: Unit, error: BaseException | str) -> dict[str, Any]:
    text = error if isinstance(error, str) else f"{type(error).__name__}: {error}"
    return {"cell": unit.cell, "seed": unit.seed, "series": unit.series, "status": "failed",
            "fields": unit.fields, "wall_s": None, "error": " ".join(str(text).split())[:500],
            "eval": {}, "eval_best": {}, "snapshots": {}, "baselines": {}, "train": {}}


def plan(sweep: Sweep, out: str | Path) -> tuple[Path, list[Unit], dict[Key, dict[str, Any]],
                                                  list[Unit]]:
    """Check everything before any work, writing nothing (the folder ``out`` is created when
    missing): ``out`` can be written and holds no other sweep, the learners are installed.
    Returns (out, every unit, the rows so far, the units to run)."""
    out = check_output_dir(out, "--out")
    check_folder(sweep, out)
    units = units_of(sweep, out)
    rows = latest(read_rows(out / "results.jsonl"))
    todo = [u for u in units if rows.get((u.cell, u.seed), {}).get("status") != "done"]
    missing = missing_for([u.learner for u in todo])
    if missing:
        raise SweepError(missing)
    return out, units, rows, todo


def run_sweep(sweep: Sweep, out: str | Path, workers: int | None = None, address: str | None = None,
              progress: bool = True,
              task_fn: Callable[[list[Unit]], list[dict[str, Any]]] = run_cell) -> list[dict[str, Any]]:
    """Run every unfinished unit of ``sweep`` into ``out``; the rows of every unit (finished
    ones included). ``workers``: local Ray CPUs (default: the machine's cores). ``task_fn``
    runs one Ray task: a list of units (one cell's seeds, or one unit) -> their rows. Ray is
    reached (or refused) before anything is written."""
    import ray

    out, units, rows, todo = plan(sweep, out)
    started = start_ray(workers or os.cpu_count() or 1, address) if todo else False
    try:
        prepare_folder(sweep, out)
        write_outputs(out, sweep.settings.name, [c.id for c in sweep.cells], list(rows.values()))
        if todo:
            _run_units(sweep, out, rows, todo, progress, task_fn)
    finally:
        if started:
            ray.shutdown()
    return [rows[(u.cell, u.seed)] for u in units if (u.cell, u.seed) in rows]


def _run_units(sweep: Sweep, out: Path, rows: dict[Key, dict[str, Any]], todo: list[Unit],
               progress: bool, task_fn: Callable[[list[Unit]], list[dict[str, Any]]]) -> None:
    """Submit ``todo`` to Ray and record each row as it comes (into ``rows`` and the folder);
    SIGINT / SIGTERM: :func:`stop_units`, then ``KeyboardInterrupt``."""
    import ray

    monitor = ray.remote(num_cpus=0)(Monitor).remote()
    remote = ray.remote(max_retries=RETRIES, num_cpus=1)(_task)
    reporting = Reporting(task_fn, monitor)
    pending = {remote.remote(reporting, g): g for g in groups_of(todo, sweep.settings.side_by_side)}
    bar = SweepBar(sweep, {k for k, r in rows.items() if r.get("status") == "done"}, progress)
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            if not ready:
                bar.show(_snapshot(monitor))
                continue
            group = pending.pop(ready[0])
            _record(sweep, out, rows, group, _rows_of(ready[0], group), bar)
    except KeyboardInterrupt:
        for group, finished in stop_units(pending, monitor):
            _record(sweep, out, rows, group, finished, bar)
        raise
    finally:
        signal.signal(signal.SIGTERM, old_term)
        bar.close()
        ray.kill(monitor)


def _task(reporting: Reporting, units: list[Unit]) -> list[dict[str, Any]]:
    """One Ray task: the sweep's task function on ``units``, reporting to the monitor.

    ``ray.cancel(force=False)`` stops a running task by simulating a SIGINT in its main thread,
    which does nothing while SIGINT is ignored, as it is in every process started from a
    background job of a non-interactive shell (``nohup mamtp ... &`` in a script, cron) and in
    the Ray workers it starts; the training would then never see the stop. So the task
    listens to SIGINT again (Python's default handler, which the training replaces by its own
    stop request while it trains)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, signal.default_int_handler)
    return reporting(units)


def _rows_of(ref: Any, group: list[Unit]) -> list[dict[str, Any]]:
    """The rows a finished task returned (its small files stored), or failed rows."""
    import ray

    try:
        return ray.get(ref)
    except Exception as exc:  # the worker died RETRIES + 1 times, or Ray failed
        return [_failed_row(u, exc) for u in group]


def _record(sweep: Sweep, out: Path, rows: dict[Key, dict[str, Any]], group: list[Unit],
            finished: list[dict[str, Any]], bar: SweepBar) -> None:
    """Keep a task's rows: in ``rows``, the sweep folder's files and the bar."""
    for unit, row in zip(group, finished, strict=True):
        store_returned_files(row, out)
        rows[(unit.cell, unit.seed)] = row
        if row["status"] == "done":
            bar.done.add((unit.cell, unit.seed))
        else:
            bar.write(f"sweep: {unit.cell} seed {unit.seed} failed: {row['error']}")
    write_outputs(out, sweep.settings.name, [c.id for c in sweep.cells], list(rows.values()))
    bar.show()


def _snapshot(monitor: Any) -> dict[Key, dict[str, Any]] | None:
    """The monitor's reports (None when it does not answer within a few seconds)."""
    import ray

    try:
        return ray.get(monitor.snapshot.remote(), timeout=10)
    except Exception:
        return None


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def write_bound_s(units: list[Unit], state: dict[Key, dict[str, Any]]) -> float:
    """How long (s) a stop waits for ``units`` to write their checkpoints: ``STOP_BASE_S``
    (the step under way, an evaluation in it) plus ``STOP_S_PER_MB`` for every MB to write
    (each unit's last checkpoint as measured on its disk, else its replay's size estimated)."""
    total = 0.0
    for u in units:
        measured = state.get((u.cell, u.seed), {}).get("bytes") or 0
        estimated = (int(u.train.get("replay_size", 0) or 0) * int(u.task.get("n_pursuers", 3))
                     * REPLAY_BYTES_PER_PURSUER_STEP)
        total += max(measured, estimated)
    return STOP_BASE_S + STOP_S_PER_MB * total / 1e6


def stop_units(pending: dict[Any, list[Unit]],
               monitor: Any) -> list[tuple[list[Unit], list[dict[str, Any]]]]:
    """Stop every task of ``pending``: each running unit gets a KeyboardInterrupt, writes its
    checkpoint and says so; wait for them (up to :func:`write_bound_s`; a second signal stops
    at once), then kill the rest and print how many were running and checkpointed. Returns
    the tasks that finished meanwhile with their rows."""
    import ray

    remaining, running, state, note = list(pending), [], {}, ""
    try:
        for ref in pending:
            ray.cancel(ref, force=False)
        state = _snapshot(monitor) or {}
        running = [u for g in pending.values() for u in g
                   if state.get((u.cell, u.seed), {}).get("started")]
        bound = write_bound_s(running, state)
        deadline = time.monotonic() + bound
        while remaining and time.monotonic() < deadline:
            _, remaining = ray.wait(remaining, num_returns=len(remaining), timeout=0.5)
        if remaining:
            note = f"gave up waiting after {bound:.0f} s; "
    except KeyboardInterrupt:  # a second signal: stop at once
        note = "stopped at once by a second signal; "
    for ref in remaining:
        ray.cancel(ref, force=True)
    finished = [(g, rows) for ref, g in pending.items() if ref not in remaining
                for rows in _returned(ref)]
    state = _snapshot(monitor) or state
    keys = {(u.cell, u.seed) for u in running}
    keys |= {k for k, v in state.items() if v.get("stopped") is not None}
    returned = {(u.cell, u.seed) for g, _ in finished for u in g}  # finished meanwhile: kept
    saved = sum(state.get(k, {}).get("stopped") is True or k in returned for k in keys)
    print(f"sweep: interrupted; {note}{len(keys)} running unit(s), {saved} checkpointed, "
          "resumable with the same command", file=sys.stderr)
    return finished


def _returned(ref: Any) -> list[list[dict[str, Any]]]:
    """The rows of a finished task, as a list of one (none: it was cancelled or failed)."""
    import ray

    try:
        return [ray.get(ref, timeout=5)]
    except Exception:
        return []


def describe(sweep: Sweep) -> str:
    """One line: the sweep's size."""
    s = sweep.settings
    return (f"sweep {s.name}: {len(sweep.cells)} cells x {len(s.seeds)} seeds = "
            f"{len(sweep.units())} units; evaluated in {', '.join(s.evaluate)}"
            f"{'; baselines ' + ', '.join(s.baselines) if s.baselines else ''}")



def announce(sweep: Sweep, todo: list[Unit], workers: int, address: str | None) -> str:
    """One line before the work: the sweep's size, the units to run and their estimated
    core-hours and wall time (``mamtp.sweep.cost``)."""
    cells = {cell.id: cell for cell in sweep.cells}
    cost = pending_cost_s(sweep, [cells[u.cell] for u in todo])
    tasks = len(groups_of(todo, sweep.settings.side_by_side))
    return (f"{describe(sweep)}; {len(todo)} to run, "
            f"{estimate_text(cost, min(workers, max(1, tasks)), address)}")
