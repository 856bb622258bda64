"""One unit of a sweep: one (cell, seed). Train with the cell's learner, then evaluate.

Everything that depends on the learner goes through its entry in ``mamtp.training.learners``. A unit
trains into ``DIR/runs/<cell>/seed<k>/`` (MATD3: resuming from its last checkpoint when the
folder holds one, starting afresh when it holds none; any learner: not at all when its
``run.json`` says it finished), then evaluates the learner's final (MATD3 ``policy.pt``, PPO
``ppo_shared.zip``) and best (MATD3 ``policy_best.pt``, unless ``evaluate_best`` is off) policy
on the sweep's sims, every snapshot on the ``snapshots`` sims, and the scripted baselines on
the same evaluation episodes (once per cell, cached in ``DIR/baselines/``). It returns its
result row; it raises nothing: a failure is a row with ``status`` ``failed``.
"""

from __future__ import annotations

import json
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mamtp.training.learners import LEARNERS, Learner, LearnerEntry, Run, learner
from mamtp_mj.evaluation.report import evaluation_report
from mamtp_mj.files import write_bytes_atomic, write_text_atomic
from mamtp_mj.sim3d.safety import DEFAULT as DEFAULT_SAFETY
from mamtp_mj.task import TaskConfig, task_from_dict

# small files of a run that travel back to the driver with the row (a cluster's workers may
# write on another machine's disk); the checkpoint pairs (checkpoint.pt + replay.pt, the previous
# pair *.prev.pt) stay where they were written
RETURNED_FILES = tuple(dict.fromkeys(f for entry in LEARNERS.values() for f in entry.run_files))
ROW_KEYS = {"final": "eval", "best": "eval_best"}  # a policy's role -> the row key of its reports


@dataclass(frozen=True)
class Unit:
    """Everything a worker needs for one unit, as plain data (it travels to Ray workers)."""

    cell: str
    seed: int
    fields: dict[str, Any]
    task: dict[str, Any]
    train: dict[str, Any]
    settings: dict[str, Any]  # the resolved [sweep] table (baselines: the cell's own)
    out: str  # the sweep folder
    series: str | None = None
    learner: str = Learner.MATD3.value
    ppo: dict[str, Any] = field(default_factory=dict)  # the resolved [ppo] table

    @property
    def run_dir(self) -> Path:
        return Path(self.out) / "runs" / self.cell / f"seed{self.seed}"

    @property
    def entry(self) -> LearnerEntry:
        """The unit's learner (``mamtp.training.learners``)."""
        return learner(self.learner)

    @property
    def learner_settings(self) -> dict[str, Any]:
        """The resolved settings table of the unit's learner (``train`` or ``ppo``)."""
        return getattr(self, self.entry.table)


def finished_run(unit: Unit) -> dict[str, Any] | None:
    """The run summary (``run.json``) of a unit whose training is complete, else None."""
    return unit.entry.finished(unit.run_dir, unit.learner_settings)


def train_unit(unit: Unit) -> dict[str, Any]:
    """Train (or finish training) the unit's run alone; the run summary."""
    return _train_units([unit], side_by_side=False)[0]


def train_cell(units: list[Unit]) -> list[dict[str, Any]]:
    """Train the units of one cell with its learner; their run summaries, in order. A finished
    run is not trained again. MATD3: side by side in this process (``side_by_side``, and more
    than one unit) when none has started or all stopped at one checkpoint; else each alone (a
    fresh start or a resume from its own checkpoint)."""
    done = [finished_run(u) for u in units]
    trained = iter(_train_units([u for u, s in zip(units, done, strict=True) if s is None]))
    return [s if s is not None else next(trained) for s in done]


def _train_units(units: list[Unit], side_by_side: bool | None = None) -> list[dict[str, Any]]:
    """Train the units of one cell (one learner, one task, one settings table) with their
    learner; ``side_by_side`` None: the sweep's setting."""
    if not units:
        return []
    first = units[0]
    together = first.settings.get("side_by_side", True) if side_by_side is None else side_by_side
    return first.entry.train(first.task, first.learner_settings,
                             [Run(u.seed, u.run_dir) for u in units], side_by_side=together,
                             progress=False, tensorboard=True)


def _in_sweep(unit: Unit, path: Path) -> str:
    """``path`` as the row records it: relative to the sweep folder (portable with it)."""
    return path.relative_to(unit.out).as_posix()


def _evaluate(task: TaskConfig, policy: Any, name: str, checkpoint: str | None,
              settings: dict[str, Any], sims: Sequence[str] | None = None) -> dict[str, Any]:
    out = {}
    for sim in settings["evaluate"] if sims is None else sims:
        episodes = settings["episodes_2d"] if sim == "2d" else settings["episodes_3d"]
        out[sim] = evaluation_report(task, policy, sim=sim, episodes=episodes,
                                     seed=settings["eval_seed"], sensors=settings["sensors"],
                                     safety=settings.get("safety", DEFAULT_SAFETY),
                                     policy_name=name, checkpoint=checkpoint,
                                     workers=1)  # Ray gave this unit one core
    return out


def baselines(unit: Unit) -> dict[str, Any]:
    """The scripted baselines on the cell's task and the unit's evaluation episodes, computed
    once per cell (``DIR/baselines/<cell>.json``; every seed of a cell shares them)."""
    from mamtp_mj.evaluation.scripted import SCRIPTED, scripted_policy

    if not unit.settings["baselines"]:
        return {}
    cache = Path(unit.out) / "baselines" / f"{unit.cell}.json"
    if cache.is_file():
        return json.loads(cache.read_text())
    task = task_from_dict(unit.task)
    out = {}
    for name in unit.settings["baselines"]:
        policy, task_used = scripted_policy(name, task)  # pn, encircle: the rate entries on
        out[name] = _evaluate(task_used, policy, SCRIPTED[name].description, None, unit.settings)
    write_text_atomic(cache, json.dumps(out, default=str))
    return out


def _error_line(exc: BaseException) -> str:
    last = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    where = f" ({Path(last.filename).name}:{last.lineno})" if last else ""
    return f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}{where}"


def _policy_files(unit: Unit) -> list[tuple[str, Path]]:
    """(row key, file) of the policies a unit evaluates: those its run folder holds, the best
    one unless ``evaluate_best`` is off."""
    files = unit.entry.policy_files(unit.run_dir)
    if not unit.settings.get("evaluate_best", True):
        files.pop("best", None)
    return [(ROW_KEYS[role], path) for role, path in files.items()]


def evaluate_snapshots(unit: Unit, task: TaskConfig) -> dict[str, dict[str, Any]]:
    """Every evaluated policy of the training (``snapshots/policy_epNNNNNN.pt``) on the
    ``snapshots`` sims: ``{episode: {sim: report}}`` (the reports without their task)."""
    sims = unit.settings.get("snapshots") or []
    if not sims:
        return {}
    out = {}
    for episode, path in unit.entry.snapshots(unit.run_dir):
        shown = _in_sweep(unit, path)
        reports = _evaluate(task, unit.entry.load_policy(path, task), f"checkpoint {shown}", shown,
                            unit.settings, sims)
        out[str(episode)] = {
            sim: {k: v for k, v in r.items() if k != "task"} for sim, r in reports.items()}
    return out


def evaluate_unit(unit: Unit, summary: dict[str, Any]) -> dict[str, Any]:
    """The row of a trained unit: its final (and best) policy, its snapshots and the baselines
    evaluated."""
    task = task_from_dict(unit.task)
    row: dict[str, Any] = {"eval": {}, "eval_best": {}}
    for key, path in _policy_files(unit):
        shown = _in_sweep(unit, path)
        row[key] = _evaluate(task, unit.entry.load_policy(path, task), f"checkpoint {shown}",
                             shown, unit.settings)
    row["snapshots"] = evaluate_snapshots(unit, task)
    row["baselines"] = baselines(unit)
    keys = ("episodes", "timesteps", "wall_s", "best_eval", "final_eval")
    row["train"] = {k: summary.get(k) for k in keys if k in summary}
    return row


def run_cell(units: list[Unit]) -> list[dict[str, Any]]:
    """Train and evaluate the units of one cell; their result rows (``status`` ``done`` or
    ``failed``), each with the small run files it returns to the driver."""
    import torch

    from mamtp_mj.evaluation.episodes import nan_to_none

    torch.set_num_threads(1)  # small networks: one thread each, one process per core
    start = time.perf_counter()
    try:
        summaries: list[dict[str, Any] | BaseException] = list(train_cell(units))
    except Exception as exc:  # every unit of the cell failed with it
        summaries = [exc] * len(units)
    train_s = (time.perf_counter() - start) / len(units)  # side by side: shared equally
    rows = []
    for unit, summary in zip(units, summaries, strict=True):
        t0 = time.perf_counter()
        row: dict[str, Any] = {"cell": unit.cell, "seed": unit.seed, "series": unit.series,
                               "status": "failed", "fields": unit.fields, "wall_s": 0.0,
                               "error": None, "eval": {}, "eval_best": {}, "snapshots": {},
                               "baselines": {}, "train": {}}
        try:
            if isinstance(summary, BaseException):
                raise summary
            row.update(evaluate_unit(unit, summary), status="done")
        except Exception as exc:  # a failed unit is a row, not a crash of the sweep
            row["error"] = _error_line(exc)
        row["wall_s"] = train_s + time.perf_counter() - t0
        row = nan_to_none(row)
        row["files"] = {name: (unit.run_dir / name).read_bytes() for name in RETURNED_FILES
                        if (unit.run_dir / name).is_file()}
        rows.append(row)
    return rows


def run_unit(unit: Unit) -> dict[str, Any]:
    """Train (alone) and evaluate one unit; its result row."""
    return run_cell([unit])[0]


def store_returned_files(row: dict[str, Any], out: str | Path) -> None:
    """Write the run files a row carries into the driver's sweep folder (pops them from it)."""
    run_dir = Path(out) / "runs" / row["cell"] / f"seed{row['seed']}"
    for name, data in (row.pop("files", None) or {}).items():
        target = run_dir / name
        if not target.is_file() or target.read_bytes() != data:
            write_bytes_atomic(target, data)
