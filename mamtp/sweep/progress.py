"""What the driver knows of its running units: a small Ray actor (:class:`Monitor`) that each
Ray task tells when it starts, how far its units trained (polled from their run folders every
few seconds, on the worker's own disk) and, when it is stopped, whether each unit left a
checkpoint. The driver reads it for its progress bar and to count the units a stop found
running. Works the same on a cluster: nothing is read from the driver's disk.
"""

from __future__ import annotations

import csv
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mamtp.sweep.cost import LEARNER_COSTS, unit_cost_s
from mamtp.sweep.spec import Learner, Sweep
from mamtp.sweep.unit import Unit, finished_run

POLL_S = 2.0  # how often a task reads its units' run folders and the driver the monitor
CHECKPOINT_FILES = ("checkpoint.pt", "replay.pt")  # what a stopped MATD3 unit resumes from
Key = tuple[str, int]  # (cell, seed)


class Monitor:
    """The units' reports, by (cell, seed): ``started`` (its task began), ``episode`` (training
    episodes done), ``trained`` (training complete: evaluation under way), ``bytes`` (its last
    checkpoint's size on disk) and ``stopped`` (None while running; True / False: a stop found
    it running and it left / did not leave a checkpoint to resume from)."""

    def __init__(self) -> None:
        self.units: dict[Key, dict[str, Any]] = {}

    def report(self, key: Key, **fields: Any) -> None:
        self.units.setdefault(tuple(key), {"started": True, "stopped": None}).update(fields)

    def snapshot(self) -> dict[Key, dict[str, Any]]:
        return {k: dict(v) for k, v in self.units.items()}


def unit_state(unit: Unit) -> dict[str, Any]:
    """How far ``unit`` is, from its run folder: the last evaluated episode (``metrics.csv``),
    whether its training finished (``run.json``) and the bytes of its checkpoint files."""
    run_dir = unit.run_dir
    total = int(unit.learner_settings.get("episodes", 0) or 0)
    trained = finished_run(unit) is not None
    return {"episode": total if trained else last_episode(run_dir / "metrics.csv"),
            "trained": trained,
            "bytes": sum((run_dir / f).stat().st_size for f in CHECKPOINT_FILES
                         if (run_dir / f).is_file())}


def last_episode(path: Path) -> int:
    """The ``episode`` of the last row of a ``metrics.csv`` (0: no file or no row yet)."""
    try:
        rows = list(csv.DictReader(path.read_text().splitlines()))
    except OSError:
        return 0
    try:
        return int(float(rows[-1]["episode"])) if rows else 0
    except (KeyError, ValueError):
        return 0


def left_checkpoint(unit: Unit, since: float) -> bool:
    """Whether a stopped ``unit`` loses nothing: its training finished, or its run folder holds
    checkpoint files written after ``since`` (time.time(), s)."""
    if finished_run(unit) is not None:
        return True
    files = [unit.run_dir / f for f in CHECKPOINT_FILES]
    return all(f.is_file() for f in files) and (unit.run_dir / CHECKPOINT_FILES[0]).stat().st_mtime >= since


@dataclass
class Reporting:
    """A Ray task's function: ``task_fn`` on its units, telling ``monitor`` (an actor handle)
    that they started, how far they are (every ``poll_s`` s, from a thread) and, when the task
    is stopped (``KeyboardInterrupt``, after the trainer wrote its checkpoint), whether each
    left one; then the interrupt goes on to Ray."""

    task_fn: Callable[[list[Unit]], list[dict[str, Any]]]
    monitor: Any
    poll_s: float = POLL_S

    def __call__(self, units: list[Unit]) -> list[dict[str, Any]]:
        import ray

        since = time.time() - 1.0  # file times are coarse on some file systems
        for u in units:
            self.monitor.report.remote((u.cell, u.seed), started=True, **unit_state(u))
        done = threading.Event()
        poller = threading.Thread(target=self._poll, args=(units, done), daemon=True)
        poller.start()
        try:
            return self.task_fn(units)
        except KeyboardInterrupt:
            done.set()
            poller.join()  # its last report before this one
            ray.get([self.monitor.report.remote((u.cell, u.seed), stopped=left_checkpoint(u, since),
                                                **unit_state(u)) for u in units])
            raise
        finally:
            done.set()

    def _poll(self, units: Sequence[Unit], done: threading.Event) -> None:
        while not done.wait(self.poll_s):
            for u in units:
                try:
                    self.monitor.report.remote((u.cell, u.seed), **unit_state(u))
                except Exception:  # a file half written, or the driver gone: try again later
                    continue


# ---- the driver's bar ----
@dataclass
class SweepBar:
    """The driver's progress bar: the sweep's estimated work (the cost model's CPU seconds of
    each unit, training and evaluation apart) done so far, with an ETA, and in words the
    training episodes done, the units finished and those under evaluation."""

    sweep: Sweep
    done: set[Key]  # the units finished (their rows are in)
    enabled: bool = True

    def __post_init__(self) -> None:
        from tqdm import tqdm

        cells = {(cell.id, seed): cell for cell, seed in self.sweep.units()}
        self.train_s = {k: LEARNER_COSTS[c.learner].train_s(self.sweep, c) for k, c in cells.items()}
        self.total_s = {k: unit_cost_s(self.sweep, c) for k, c in cells.items()}
        self.episodes = {k: int(getattr(c.train, "episodes", 0)) if c.learner == Learner.MATD3
                         else 0 for k, c in cells.items()}
        self.state: dict[Key, dict[str, Any]] = {}
        self.bar = tqdm(total=round(sum(self.total_s.values()), 1), initial=self.work_done(),
                        desc=f"sweep {self.sweep.settings.name}", disable=not self.enabled,
                        smoothing=0.0, bar_format="{desc}: {percentage:3.0f}%|{bar}| "
                        "[{elapsed}<{remaining}{postfix}]")
        self.bar.set_postfix_str(self.words(), refresh=False)

    def trained(self, key: Key) -> int:
        """Training episodes done of unit ``key``."""
        if key in self.done:
            return self.episodes[key]
        return min(self.episodes[key], int(self.state.get(key, {}).get("episode", 0)))

    def work_done(self) -> float:
        """Estimated CPU seconds of work done: finished units whole, running ones their share
        of training (all of it once their evaluation is under way)."""
        out = 0.0
        for key, total in self.total_s.items():
            st = self.state.get(key, {})
            if key in self.done:
                out += total
            elif st.get("trained"):
                out += self.train_s[key]
            elif self.episodes[key]:
                out += self.train_s[key] * self.trained(key) / self.episodes[key]
        return round(out, 1)

    def words(self) -> str:
        evaluating = sum(bool(v.get("trained")) for k, v in self.state.items() if k not in self.done)
        return (f"{sum(map(self.trained, self.total_s))}/{sum(self.episodes.values())} episodes, "
                f"{len(self.done)}/{len(self.total_s)} units" + (f", {evaluating} evaluating"
                                                                  if evaluating else ""))

    def show(self, state: dict[Key, dict[str, Any]] | None = None) -> None:
        """Redraw with the monitor's latest ``state`` (None: the last one)."""
        if state is not None:
            self.state = state
        self.bar.n = min(self.bar.total, self.work_done())
        self.bar.set_postfix_str(self.words(), refresh=False)
        self.bar.refresh()

    def write(self, text: str) -> None:
        self.bar.write(text)

    def close(self) -> None:
        self.bar.close()
