"""``mamtp experiment FIG --reevaluate``: evaluate a figure's trained policies again, training
nothing.

The policies are those of the figure's sweep folder ``DIR/sweeps/<sweep>/`` (each finished
unit's final policy, ``policy.pt`` or ``ppo_shared.zip``), on the cells its ``sweep.toml``
resolved; the scripted baselines are evaluated on the same episodes. The settings of a
re-evaluation come from one place, :func:`settings_for` (:class:`EvalSettings`: the sims,
the episode counts, the evaluation seed and the MuJoCo settings, the sweep's own unless given;
a new 3D setting is one field there), and name its folder, ``DIR/sweeps/<sweep>/reevaluations/
<tag>/`` (:meth:`EvalSettings.tag`), so that re-evaluations with other settings sit side by
side with the sweep's own rows:

- ``results.jsonl``: one row per unit (``cell``, ``seed``, ``series``, ``status``, ``eval``
  ``{sim: report}`` of the re-evaluated sims), rewritten atomically as each unit finishes; a
  rerun skips the units with a ``done`` row;
- ``baselines/<cell>.json``: the baselines' reports of a cell (once per cell);
- ``reevaluation.json``: the settings, the commits whose code evaluated its rows (``commit``
  the last) and the figures drawn from it.

The figures drawn from it (``DIR/reevaluations/<tag>/figN.{json,md,png}``) take each unit's
re-evaluated sims from here and the others from the sweep's own rows. A re-evaluation with the
sweep's own settings reproduces the sweep's evaluation rows exactly (the same evaluation code,
:func:`mamtp.sweep.unit._evaluate`, on the same episodes).
"""

from __future__ import annotations

import json
import os
import sys
import tomllib
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

from mamtp.sweep.cost import EVAL2D_S_PER_STEP_3V3, UNIT_OVERHEAD_S, duration
from mamtp.sweep.records import latest, read_rows, write_rows
from mamtp_mj.evaluation.eval3d import episodes_per_s
from mamtp_mj.files import write_text_atomic
from mamtp_mj.sim3d.safety import DEFAULT as DEFAULT_SAFETY
from mamtp_mj.sim3d.safety import check_name

FOLDER = "reevaluations"
META = "reevaluation.json"
DONE = "done"


class ReevaluateError(ValueError):
    """Bad input or a sweep folder without what a re-evaluation needs (one line, exit 2)."""


@dataclass(frozen=True)
class EvalSettings:
    """What a re-evaluation evaluates with. ``episodes_2d`` None: 2D is not re-evaluated.
    ``sensors``: the MuJoCo sensor preset (the sweep's). ``eval_seed``: the evaluation seed
    (the sweep's: the same episodes). ``safety``: the MuJoCo safety filter (the current
    default unless asked, docs/safety.md)."""

    episodes_3d: int
    episodes_2d: int | None
    sensors: str
    eval_seed: int
    safety: str = DEFAULT_SAFETY

    @property
    def sims(self) -> list[str]:
        return [*(["2d"] if self.episodes_2d is not None else []), "3d"]

    def tag(self) -> str:
        """The folder name of these settings: ``3d-<episodes>-<sensors>-<safety>[-2d-<episodes>]``,
        with ``-seed<k>`` for an evaluation seed other than 0."""
        parts = ["3d", str(self.episodes_3d), self.sensors, self.safety]
        if self.episodes_2d is not None:
            parts += ["2d", str(self.episodes_2d)]
        if self.eval_seed:
            parts.append(f"seed{self.eval_seed}")
        return "-".join(parts)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def unit_settings(self, sweep_settings: dict[str, Any]) -> dict[str, Any]:
        """The ``[sweep]`` table a unit evaluates with (:func:`mamtp.sweep.unit._evaluate`)."""
        return {**sweep_settings, "evaluate": self.sims, "sensors": self.sensors,
                "safety": self.safety, "eval_seed": self.eval_seed, "episodes_3d": self.episodes_3d,
                "episodes_2d": self.episodes_2d or sweep_settings.get("episodes_2d", 1)}


def settings_for(sweep_settings: dict[str, Any], episodes_3d: int | None,
                 episodes_2d: int | None, safety: str | None = None) -> EvalSettings:
    """A re-evaluation's settings: the episode counts given (3D: the sweep's when None; 2D: not
    re-evaluated when None), the safety filter given (None: the current default), everything
    else the sweep's ``[sweep]`` table."""
    return EvalSettings(episodes_3d=int(episodes_3d or sweep_settings.get("episodes_3d", 100)),
                        episodes_2d=episodes_2d, sensors=str(sweep_settings.get("sensors", "rtk")),
                        eval_seed=int(sweep_settings.get("eval_seed", 0)),
                        safety=DEFAULT_SAFETY if safety is None else check_name(safety))


# ---- the sweep folder ----
@dataclass(frozen=True)
class Job:
    """One evaluation of a re-evaluation: a unit's final policy (``seed`` >= 0) or a cell's
    baselines (``seed`` None), as plain data for a worker process."""

    folder: str
    cell: dict[str, Any]
    seed: int | None
    settings: dict[str, Any]  # EvalSettings.unit_settings of the cell's [sweep] table
    baselines: tuple[str, ...] = ()

    @property
    def key(self) -> tuple[str, int | None]:
        return self.cell["id"], self.seed


def read_sweep(folder: Path) -> tuple[dict[str, Any], dict[str, dict[str, Any]],
                                       dict[str, tuple[str, ...]]]:
    """A sweep folder's ``[sweep]`` table, resolved cells by id and each cell's baselines."""
    path = folder / "sweep.toml"
    if not path.is_file() or not (folder / "results.jsonl").is_file():
        raise ReevaluateError(f"no sweep results in {str(folder)!r}: run the figure first")
    resolved = tomllib.loads(path.read_text())
    settings = resolved.get("sweep", {})
    own = {s["name"]: s.get("baselines") for s in resolved.get("series", [])}
    cells = {c["id"]: c for c in resolved.get("resolved", [])}
    baselines = {cid: tuple(own.get(c.get("series")) if own.get(c.get("series")) is not None
                            else settings.get("baselines", [])) for cid, c in cells.items()}
    return settings, cells, baselines


def jobs_of(folder: Path, es: EvalSettings) -> list[Job]:
    """Every evaluation a re-evaluation of ``folder`` makes: each finished unit, and the
    baselines of each cell that has them and a finished unit."""
    settings, cells, baselines = read_sweep(folder)
    unit_settings = es.unit_settings(settings)
    done = [r for r in latest(read_rows(folder / "results.jsonl")).values()
            if r["status"] == DONE and r["cell"] in cells]
    jobs = [Job(str(folder), cells[r["cell"]], int(r["seed"]), unit_settings)
            for r in sorted(done, key=lambda r: (r["cell"], r["seed"]))]
    with_units = dict.fromkeys(r["cell"] for r in sorted(done, key=lambda r: r["cell"]))
    jobs += [Job(str(folder), cells[c], None, unit_settings, baselines[c])
             for c in with_units if baselines[c]]
    return jobs


def job_cost_s(job: Job) -> float:
    """Estimated CPU seconds of one job (the sweep's cost model's evaluation rates)."""
    task = job.cell["task"]  # the cell's resolved task: every field present
    n = int(task["n_pursuers"])
    steps = min(int(task["max_steps"]), 80 * n)
    s = job.settings
    one = s["episodes_3d"] / episodes_per_s(n, float(task["dt"]))  # one process
    if "2d" in s["evaluate"]:
        one += s["episodes_2d"] * steps * EVAL2D_S_PER_STEP_3V3 * (n / 3) ** 0.7
    return UNIT_OVERHEAD_S + one * (len(job.baselines) if job.seed is None else 1)


# ---- one job (in a worker) ----
def run_job(job: Job) -> dict[str, Any]:
    """Evaluate one job; its row (a policy) or ``{name: {sim: report}}`` (baselines), with
    ``status``. Raises nothing: a failure is ``status`` ``failed`` with its error line."""
    import torch

    from mamtp.sweep.unit import _error_line
    from mamtp_mj.evaluation.episodes import nan_to_none

    torch.set_num_threads(1)
    out: dict[str, Any] = {"cell": job.cell["id"], "seed": job.seed,
                           "series": job.cell.get("series"), "status": "failed", "error": None}
    try:
        out.update(_policy_reports(job) if job.seed is not None else _baseline_reports(job),
                   status=DONE)
    except Exception as exc:  # a failed evaluation is a row, not a crash
        out["error"] = _error_line(exc)
    return nan_to_none(out)


def _policy_reports(job: Job) -> dict[str, Any]:
    from mamtp.sweep.unit import _evaluate
    from mamtp.training.learners import learner
    from mamtp_mj.task import task_from_dict

    entry = learner(job.cell.get("learner", "matd3"))
    run_dir = Path(job.folder) / "runs" / job.cell["id"] / f"seed{job.seed}"
    path = entry.policy_files(run_dir).get("final")
    if path is None:
        raise FileNotFoundError(f"no final policy in {run_dir}")
    task = task_from_dict(job.cell["task"])
    shown = path.relative_to(Path(job.folder)).as_posix()
    return {"eval": _evaluate(task, entry.load_policy(path, task), f"checkpoint {shown}", shown,
                              job.settings)}


def _baseline_reports(job: Job) -> dict[str, Any]:
    from mamtp.sweep.unit import _evaluate
    from mamtp_mj.evaluation.scripted import SCRIPTED, scripted_policy
    from mamtp_mj.task import task_from_dict

    task = task_from_dict(job.cell["task"])
    out = {}
    for name in job.baselines:
        policy, task_used = scripted_policy(name, task)
        out[name] = _evaluate(task_used, policy, SCRIPTED[name].description, None, job.settings)
    return {"baselines": out}


# ---- the driver ----
def target(folder: Path, es: EvalSettings) -> Path:
    return folder / FOLDER / es.tag()


def _finished(where: Path) -> tuple[dict[tuple[str, int], dict[str, Any]], set[str]]:
    rows = {k: r for k, r in latest(read_rows(where / "results.jsonl")).items()
            if r["status"] == DONE}
    cached = {p.stem for p in (where / "baselines").glob("*.json")}
    return rows, cached


def pending_jobs(folder: Path, es: EvalSettings) -> list[Job]:
    """The jobs of :func:`jobs_of` not finished in the re-evaluation folder."""
    rows, cached = _finished(target(folder, es))
    return [j for j in jobs_of(folder, es)
            if (j.seed is None and j.cell["id"] not in cached)
            or (j.seed is not None and (j.cell["id"], j.seed) not in rows)]


def merged_meta(path: Path, es: EvalSettings, meta: dict[str, Any], ran: bool) -> dict[str, Any]:
    """``reevaluation.json`` after one more call: the settings, ``meta``'s fields, the union of
    the figures drawn from it so far, and ``commits``: every commit whose code evaluated some
    of its rows (``commit``, the last of them; a call that evaluated nothing adds none)."""
    before = json.loads(path.read_text()) if path.is_file() else {}
    commits = list(before.get("commits") or ([before["commit"]] if before.get("commit") else []))
    if ran and meta.get("commit") and meta["commit"] not in commits:
        commits.append(meta["commit"])
    figures = sorted({*before.get("figures", []), *meta.get("figures", [])})
    return {"settings": es.to_dict(), **meta, "figures": figures,
            "commit": commits[-1] if commits else meta.get("commit"), "commits": commits}


def reevaluate(folder: str | Path, es: EvalSettings, workers: int = 1, progress: bool = True,
               meta: dict[str, Any] | None = None) -> int:
    """Re-evaluate the sweep folder ``folder`` with ``es`` (resumable, ``workers`` processes);
    the number of failed jobs."""
    folder = Path(folder)
    todo = pending_jobs(folder, es)
    where = target(folder, es)
    total = len(jobs_of(folder, es))
    cost = sum(job_cost_s(j) for j in todo)
    print(f"reevaluate {folder.name} with {es.tag()}: {len(todo)} of {total} evaluations to run; "
          f"estimated {duration(cost, 'core-')}, {duration(cost / max(1, workers))} on {workers} "
          f"worker(s); rows in {where}", file=sys.stderr)
    where.mkdir(parents=True, exist_ok=True)
    write_text_atomic(where / META, json.dumps(merged_meta(where / META, es, meta or {},
                                                           ran=bool(todo)), indent=1) + "\n")
    rows = list(latest(read_rows(where / "results.jsonl")).values())
    failed = 0
    for job, result in _results(todo, workers, progress):
        if result["status"] != DONE:
            failed += 1
            print(f"reevaluate: {job.cell['id']} seed {job.seed}: {result['error']}",
                  file=sys.stderr)
        if job.seed is None:
            if result["status"] == DONE:
                write_text_atomic(where / "baselines" / f"{job.cell['id']}.json",
                                  json.dumps(result["baselines"], default=str))
            continue
        rows = [r for r in rows if (r["cell"], r["seed"]) != job.key] + [result]
        write_rows(where / "results.jsonl", rows)
    return failed


def _results(todo: Sequence[Job], workers: int, progress: bool):
    """(job, result) as each finishes: in this process for one worker, else in a pool of
    ``workers`` processes; with a progress bar."""
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc="reevaluate", unit="eval", disable=not progress,
               file=sys.stderr)
    try:
        if workers <= 1 or len(todo) <= 1:
            for job in todo:
                yield job, run_job(job)
                bar.update(1)
            return
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            futures = {pool.submit(run_job, job): job for job in todo}
            for future in as_completed(futures):
                yield futures[future], future.result()
                bar.update(1)
    finally:
        bar.close()


def overlay(folder: Path, es: EvalSettings, rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The sweep's rows with each unit's re-evaluated sims (and its cell's baselines') in place
    of its own; units not re-evaluated are left out."""
    where = target(folder, es)
    new, _ = _finished(where)
    out = []
    for row in rows:
        again = new.get((row["cell"], int(row["seed"])))
        if again is None:
            continue
        merged = {**row, "eval": {**row.get("eval", {}), **again["eval"]}}
        cache = where / "baselines" / f"{row['cell']}.json"
        if cache.is_file():
            base = json.loads(cache.read_text())
            merged["baselines"] = {name: {**row.get("baselines", {}).get(name, {}), **sims}
                                   for name, sims in base.items()}
        out.append(merged)
    return out


def default_workers() -> int:
    return os.cpu_count() or 1
