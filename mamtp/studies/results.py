"""The results table: trained runs and the scripted pursuer on the same evaluation episodes.

``python -m mamtp.studies.results OUT.md RUN_DIR...`` evaluates each run's ``policy.pt`` (and the
scripted pure-pursuit and proportional-navigation pursuers) at several relative speeds on the
same seeded episodes and writes a Markdown table plus ``OUT.json`` with every number.

The scripted pursuers fly each run's own task (every distinct task once; with no run, the
default 3v3 task), on the runs' evaluation seeds; the second table groups the runs by (task,
algorithm). With more than one task the policy and algo cells name the task. ``OUT.md`` is
checked (and its folder made) before any evaluation: an unwritable place is one line, exit 2.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mamtp.training.evaluate import checkpoint_info, load_policy
from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.evaluation.scripted import proportional_navigation_policy, pure_pursuit_policy
from mamtp_mj.files import OutputError, check_output_file, write_text_atomic
from mamtp_mj.task import TaskConfig, task_from_dict

SCRIPTED = (("scripted pure pursuit", "scripted"), ("scripted proportional navigation", "scripted-pn"))


def task_label(task: TaskConfig) -> str:
    """A short name of a task: ``3v3 repulsive policy3``, then every field that differs from the
    paper's task for that team and setting (``observe_rates=True``, ``relative_speed=0.8``)."""
    base = TaskConfig(n_pursuers=task.n_pursuers, n_evaders=task.n_evaders,
                      evader_path=task.evader_path, allocation=task.allocation).to_dict()
    extra = [f"{k}={v}" for k, v in task.to_dict().items() if v != base[k]]
    return ", ".join([f"{task.n_pursuers}v{task.n_evaders} {task.evader_path} {task.allocation}",
                      *extra])


def _entry(run: str | Path) -> dict[str, Any]:
    """A run (its folder, or its ``policy.pt``): name, algorithm, policy path and its own task."""
    path = Path(run)
    policy_path = path / "policy.pt" if path.is_dir() else path
    info = checkpoint_info(policy_path)
    task = task_from_dict(info["task"], source=str(policy_path))
    name = path.name if path.is_dir() else path.parent.name
    return {"name": name, "algo": info.get("algo"), "path": policy_path, "task": task,
            "label": task_label(task)}


def plan_entries(runs: Sequence[str | Path], scripted: bool = True) -> list[dict[str, Any]]:
    """What :func:`evaluate_runs` evaluates, every checkpoint read (one-line errors) but nothing
    evaluated yet: the scripted pursuers on each distinct task of the runs (the relative speed
    left out: the study sets it), in order of first appearance, then the runs."""
    entries = [_entry(run) for run in runs]
    families: list[TaskConfig] = []
    for e in entries:
        family = e["task"].replace(relative_speed=1.0)
        if family not in families:
            families.append(family)
    if not entries:
        families.append(TaskConfig())
    baselines = [
        {"name": name, "algo": algo, "path": None, "task": family, "label": task_label(family)}
        for family in families for name, algo in SCRIPTED
    ]
    return (baselines if scripted else []) + entries


def evaluate_runs(
    runs: Sequence[str | Path],
    speeds: Sequence[float] = (0.8, 1.0, 1.2),
    episodes: int = 500,
    seed: int = 0,
    scripted: bool = True,
) -> list[dict[str, Any]]:
    """One row per (policy, speed): success rate, mean steps of successes, collision and
    timeout rates, per-pursuer mean return and its spread (max - min) / mean. Every policy,
    scripted or trained, runs the same ``episodes`` seeded by ``seed``; the scripted pursuers on
    each run's own task (:func:`plan_entries`; PN with the observation's rate entries)."""
    rows: list[dict[str, Any]] = []
    for e in plan_entries(runs, scripted):
        for speed in speeds:
            task = e["task"].replace(relative_speed=float(speed))
            if e["path"] is None:  # a scripted pursuer (PN needs the rate entries; pure pursuit not)
                if e["algo"] == "scripted-pn":
                    task = task.replace(observe_rates=True)
                    policy = proportional_navigation_policy(task)
                else:
                    policy = pure_pursuit_policy(task)
            else:
                policy = load_policy(e["path"], task)
            res = evaluate_2d(task, policy, episodes, seed=seed, num_envs=100)
            ret = np.array(res["per_pursuer_return"])
            rows.append({
                "policy": e["name"], "algo": e["algo"], "task": e["label"],
                "relative_speed": float(speed),
                "episodes": res["episodes"], "success_rate": res["success_rate"],
                "mean_steps_success": res["mean_steps_success"],
                "collision_rate": res["collision_rate"], "timeout_rate": res["timeout_rate"],
                "per_pursuer_return": res["per_pursuer_return"],
                "return_spread": float((ret.max() - ret.min()) / abs(ret.mean())),
            })
    return rows


def aggregate(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean and standard deviation over training seeds, per (task, algo, speed) (the shipped
    policy, a run folder named ``shipped``, is left out)."""
    out = []
    rows = [r for r in rows if r["policy"] != "shipped"]
    keys = sorted({(r["task"], r["algo"], r["relative_speed"]) for r in rows},
                  key=lambda k: (k[0], k[1] or "", k[2]))
    for task, algo, speed in keys:
        group = [r for r in rows
                 if (r["task"], r["algo"], r["relative_speed"]) == (task, algo, speed)]
        agg: dict[str, Any] = {"task": task, "algo": algo, "relative_speed": speed,
                               "runs": len(group)}
        for k in ("success_rate", "mean_steps_success", "collision_rate", "return_spread"):
            vals = [r[k] for r in group if r[k] is not None]
            agg[k] = float(np.mean(vals)) if vals else None
            agg[k + "_std"] = float(np.std(vals)) if vals else None
        out.append(agg)
    return out


def _f(x: Any, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _named(cell: Any, task: str, multi: bool) -> str:
    return f"{cell} ({task})" if multi else f"{cell}"


def to_markdown(rows: Sequence[dict[str, Any]], agg: Sequence[dict[str, Any]]) -> str:
    """The two tables; with more than one task, the policy and algo cells name the task."""
    multi = len({r["task"] for r in rows}) > 1
    lines = ["| policy | speed | success | mean steps (successes) | collision | timeout | "
             "per-pursuer return | spread |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        ret = ", ".join(f"{x:.0f}" for x in r["per_pursuer_return"])
        lines.append(f"| {_named(r['policy'], r['task'], multi)} | {r['relative_speed']} | "
                     f"{_f(r['success_rate'])} | "
                     f"{_f(r['mean_steps_success'], 1)} | {_f(r['collision_rate'])} | "
                     f"{_f(r['timeout_rate'])} | {ret} | {_f(r['return_spread'])} |")
    lines += ["", "| algo | speed | runs | success (mean +- sd) | mean steps (mean +- sd) | "
              "spread (mean +- sd) |", "|---|---|---|---|---|---|"]
    for a in agg:
        lines.append(
            f"| {_named(a['algo'], a['task'], multi)} | {a['relative_speed']} | {a['runs']} | "
            f"{_f(a['success_rate'])} +- "
            f"{_f(a['success_rate_std'])} | {_f(a['mean_steps_success'], 1)} +- "
            f"{_f(a['mean_steps_success_std'], 1)} | {_f(a['return_spread'])} +- "
            f"{_f(a['return_spread_std'])} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str]) -> int:
    """``OUT.md RUN...``: the output place and every run are checked before any evaluation (one
    line on stderr and exit status 2 when one is bad); returns the exit status."""
    usage = "usage: python -m mamtp.studies.results OUT.md RUN_DIR..."
    if argv and argv[0] in ("-h", "--help"):
        print(f"{usage}\n\n{__doc__}")
        return 0
    if not argv:
        print(usage, file=sys.stderr)
        return 2
    flags = [a for a in argv if a.startswith("-")]
    if flags:
        print(f"mamtp.studies.results: {flags[0]!r} is not allowed: the arguments are OUT.md and "
              "run folders (or policy files) only", file=sys.stderr)
        return 2
    out = Path(argv[0])
    try:
        check_output_file(out, what="OUT.md")
        check_output_file(out.with_suffix(".json"), what="OUT.md")
        plan_entries(argv[1:])
    except (OutputError, ValueError) as exc:
        print(f"mamtp.studies.results: {exc}", file=sys.stderr)
        return 2
    rows = evaluate_runs(argv[1:])
    agg = aggregate(rows)
    text = to_markdown(rows, agg)
    write_text_atomic(out, text)
    write_text_atomic(out.with_suffix(".json"), json.dumps({"rows": rows, "aggregate": agg}, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
