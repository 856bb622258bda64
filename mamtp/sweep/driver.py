"""Run a sweep's units on Ray: on this machine (a local Ray on 127.0.0.1, no dashboard) or on a
running cluster (``address``). Ray schedules; this module only submits units, collects their
rows as they finish, and keeps the sweep folder's files up to date.

Faults: a worker that dies (killed, out of memory) has its unit retried by Ray up to
``RETRIES`` times, then the unit is recorded ``failed`` with the error and the sweep goes on.
SIGINT / SIGTERM to the driver cancels the running units (each writes a checkpoint as it
stops) and keeps every finished row; the same command then resumes.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import tomli_w

from mamtp.sweep.records import latest, read_rows, write_outputs
from mamtp.sweep.spec import SWEEP_TABLE, Sweep, SweepError, changed_cells
from mamtp.sweep.unit import Unit, run_cell, store_returned_files
from mamtp.training.learners import missing_for
from mamtp.training.ppo import PPO_TABLE
from mamtp_mj.files import check_output_dir, write_text_atomic

RETRIES = 2  # Ray retries of a unit whose worker died, before it is recorded failed
WORKER_ENV = {"OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MUJOCO_GL": "egl",
              "PYOPENGL_PLATFORM": "egl"}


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
    resolved = out / "sweep.toml"
    if resolved.is_file():
        changes = changed_cells(tomllib.loads(resolved.read_text()), sweep)
        if changes:
            raise SweepError(f"--out {str(out)!r} holds a sweep whose cells differ ({changes[0]}"
                             f"{f', and {len(changes) - 1} more' if len(changes) > 1 else ''}); "
                             "choose another --out, or keep the existing cells (adding cells or "
                             "seeds is allowed)")
    write_text_atomic(resolved, tomli_w.dumps(_toml_safe(sweep.to_dict())))
    return out


def _toml_safe(value: Any) -> Any:
    """TOML has no null: drop None values (they are the defaults' "none")."""
    if isinstance(value, dict):
        return {k: _toml_safe(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_toml_safe(v) for v in value]
    return value


def start_ray(workers: int, address: str | None) -> bool:
    """Connect to the cluster at ``address`` (or ``RAY_ADDRESS``), or start a local Ray with
    ``workers`` CPUs bound to 127.0.0.1 without its dashboard. True when this call started it."""
    import ray

    if ray.is_initialized():  # the caller started (or joined) Ray already
        return False
    address = address or os.environ.get("RAY_ADDRESS") or None
    runtime_env = {"env_vars": WORKER_ENV}
    if address:
        ray.init(address=address, runtime_env=runtime_env, logging_level=logging.WARNING,
                 log_to_driver=False)
        return False
    ray.init(num_cpus=workers, include_dashboard=False, _node_ip_address="127.0.0.1",
             runtime_env=runtime_env, logging_level=logging.WARNING, log_to_driver=False)
    return True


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


def run_sweep(sweep: Sweep, out: str | Path, workers: int | None = None, address: str | None = None,
              progress: bool = True,
              task_fn: Callable[[list[Unit]], list[dict[str, Any]]] = run_cell) -> list[dict[str, Any]]:
    """Run every unfinished unit of ``sweep`` into ``out``; the rows of every unit (finished
    ones included). ``workers``: local Ray CPUs (default: the machine's cores). ``task_fn``
    runs one Ray task: a list of units (one cell's seeds, or one unit) -> their rows."""
    import ray
    from tqdm import tqdm

    out = prepare_folder(sweep, out)
    units = units_of(sweep, out)
    rows = latest(read_rows(out / "results.jsonl"))
    todo = [u for u in units if rows.get((u.cell, u.seed), {}).get("status") != "done"]
    cells = [c.id for c in sweep.cells]
    name = sweep.settings.name
    write_outputs(out, name, cells, list(rows.values()))
    if not todo:
        return list(rows.values())
    missing = missing_for([u.learner for u in todo])
    if missing:
        raise SweepError(missing)
    started = start_ray(workers or os.cpu_count() or 1, address)
    remote = ray.remote(max_retries=RETRIES, num_cpus=1)(task_fn)
    pending = {remote.remote(g): g for g in groups_of(todo, sweep.settings.side_by_side)}
    bar = tqdm(total=len(units), initial=len(units) - len(todo), desc=f"sweep {name}", unit="unit",
               disable=not progress, smoothing=0.0)
    old_term = signal.signal(signal.SIGTERM, _raise_interrupt)
    try:
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            group = pending.pop(ready[0])
            try:
                finished = ray.get(ready[0])
                for row in finished:
                    store_returned_files(row, out)
            except Exception as exc:  # the worker died RETRIES + 1 times, or Ray failed
                finished = [_failed_row(u, exc) for u in group]
            for unit, row in zip(group, finished, strict=True):
                rows[(unit.cell, unit.seed)] = row
                if row["status"] != "done":
                    bar.write(f"sweep: {unit.cell} seed {unit.seed} failed: {row['error']}")
            write_outputs(out, name, cells, list(rows.values()))
            bar.update(len(group))
    except KeyboardInterrupt:
        _cancel(pending)
        raise
    finally:
        signal.signal(signal.SIGTERM, old_term)
        bar.close()
        if started:
            ray.shutdown()
    return [rows[(u.cell, u.seed)] for u in units if (u.cell, u.seed) in rows]


def _raise_interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _cancel(pending: dict[Any, list[Unit]], grace_s: float = 20.0) -> None:
    """Cancel the running units: each gets a KeyboardInterrupt, so that its training writes a
    checkpoint before it stops; after ``grace_s`` the rest are killed."""
    import ray

    for ref in pending:
        ray.cancel(ref, force=False)
    deadline = time.monotonic() + grace_s
    remaining = list(pending)
    while remaining and time.monotonic() < deadline:
        _, remaining = ray.wait(remaining, num_returns=len(remaining), timeout=0.5)
    for ref in remaining:
        ray.cancel(ref, force=True)
    print(f"sweep: interrupted; {len(pending)} running unit(s) stopped, resumable with the same "
          "command", file=sys.stderr)


def describe(sweep: Sweep) -> str:
    """One line: the sweep's size."""
    s = sweep.settings
    return (f"sweep {s.name}: {len(sweep.cells)} cells x {len(s.seeds)} seeds = "
            f"{len(sweep.units())} units; evaluated in {', '.join(s.evaluate)}"
            f"{'; baselines ' + ', '.join(s.baselines) if s.baselines else ''}")

