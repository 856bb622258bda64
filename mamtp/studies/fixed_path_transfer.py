"""The fixed-path transfer (the paper's Section 6): policies trained against repulsive evaders,
evaluated on evaders that fly the ``circle`` and ``concentric`` paths, beside ``repulsive``.

    python -m mamtp.studies.fixed_path_transfer [--episodes 500] [--episodes-3d 20] [--seed 0]
        [--groups shipped,policy3-dao-v0.8,...] [--points-3d GROUP:SEED:PATH,...] [--workers 2]
        [--set FIELD=VALUE ...] [--out results/fixed_path_transfer]

Groups (:data:`GROUPS`): the shipped policy (DAO-MATD3 on proportional navigation, 3v3 at
relative speed 1.0, observe_rates: beyond the paper) and the quick Fig. 12 POLICY3 runs
(MATD3 and DAO-MATD3 on the paper's observation, 3v3, 400 training episodes) at relative
speeds 0.8 and 1.0, seeds 0 to 2. Each checkpoint flies its own trained task with only
``evader_path`` changed (and ``--set``), on the same seeded episodes; scripted pure pursuit
on the same task is the reference. 2D for every checkpoint; MuJoCo (rtk) for the
``--points-3d`` cells. Intervals: 95 % Wilson over one evaluation's episodes, the sample
standard deviation over a group's seeds. Writes ``transfer.json`` and ``transfer.md``.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import evaluate_2d, nan_to_none
from mamtp_mj.evaluation.intervals import sample_std as seed_std
from mamtp_mj.evaluation.intervals import wilson
from mamtp_mj.files import check_output_dir, write_text_atomic
from mamtp_mj.task import TaskConfig

PATHS = ("repulsive", "circle", "concentric")
REPO = Path(__file__).resolve().parents[2]  # the checkpoints' paths are relative to it
FIG12 = "results/experiments/sweeps/fig12/runs"
# group -> (what it is, its checkpoints by seed; seed None: one shipped policy)
GROUPS: dict[str, tuple[str, dict[int | None, str]]] = {
    "shipped": ("shipped DAO-MATD3 on PN (beyond the paper), v 1.0",
                {None: "training/shipped/policy.pt"}),
    **{f"{cell}-v{v}": (f"Fig. 12 {label}, POLICY3, v {v}",
                        {s: f"{FIG12}/{cell},relative_speed={v}/seed{s}/policy.pt" for s in (0, 1, 2)})
       for cell, label in (("policy3", "MATD3"), ("policy3-dao", "DAO-MATD3"))
       for v in ("0.8", "1.0")},
}
DEFAULT_3D = ("shipped:-:circle,shipped:-:concentric,policy3-dao-v0.8:0:circle,"
              "policy3-dao-v0.8:0:concentric,policy3-dao-v1.0:0:circle,policy3-dao-v1.0:0:concentric,"
              "policy3-v1.0:0:circle,policy3-v1.0:0:concentric")
KEPT = ("success_rate", "collision_rate", "timeout_rate", "crash_rate", "mean_steps_success")


def resolve(checkpoint: str, policy: str | None, path: str, overrides: Sequence[str]
            ) -> tuple[Callable, TaskConfig]:
    """A checkpoint (a path relative to the repository), or with ``policy`` a scripted policy,
    on the checkpoint's own task with ``evader_path = path`` and ``overrides``."""
    from mamtp.cli import resolve_policy

    sets = [*overrides, f"evader_path={path}"]
    learned, task, _ = resolve_policy(None, str(REPO / checkpoint), None, sets)
    if policy is None:
        return learned, task
    from mamtp_mj.evaluation.scripted import scripted_policy

    return scripted_policy(policy, task)


def cell(group: str, seed: int | None, path: str, sim: str, result: dict[str, Any],
         policy: str = "learned") -> dict[str, Any]:
    """One evaluation's row: its cell, the kept numbers, the Wilson interval of success."""
    eps = result["episodes"]
    row = {"group": group, "seed": seed, "path": path, "policy": policy, "sim": sim,
           "episodes": eps, **{k: result[k] for k in KEPT},
           "success_wilson": wilson(result["success_rate"] * eps, eps)}
    if "mean_tracking_error" in result:
        row["mean_tracking_error"] = result["mean_tracking_error"]
    return row


def measure_2d(groups: Sequence[str], episodes: int, seed: int, overrides: Sequence[str]
               ) -> list[dict[str, Any]]:
    """Every checkpoint of every group on every path, and pure pursuit on each group's task."""
    rows = []
    for group in groups:
        checkpoints = GROUPS[group][1]
        first = next(iter(checkpoints.values()))
        for path in PATHS:
            for s, ck in checkpoints.items():
                policy, task = resolve(ck, None, path, overrides)
                result = evaluate_2d(task, policy, episodes, seed, num_envs=min(episodes, 500))
                rows.append(cell(group, s, path, "2d", result))
            policy, task = resolve(first, "pursuit", path, overrides)
            result = evaluate_2d(task, policy, episodes, seed, num_envs=min(episodes, 500))
            rows.append(cell(group, None, path, "2d", result, policy="pursuit"))
    return rows


def measure_3d(points: Sequence[tuple[str, int | None, str]], episodes: int, seed: int,
               overrides: Sequence[str], workers: int) -> list[dict[str, Any]]:
    """The ``points`` (group, seed, path) in MuJoCo, rtk sensors, the 2D evaluation's episodes."""
    from mamtp_mj.evaluation.eval3d import evaluate_3d

    rows = []
    for group, s, path in points:
        policy, task = resolve(GROUPS[group][1][s], None, path, overrides)
        rows.append(cell(group, s, path, "3d", evaluate_3d(task, policy, episodes, seed,
                                                           workers=workers)))
    return rows


def group_rows(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per (group, path, sim, policy): the mean success over its seeds, their sample std."""
    out: dict[tuple, dict[str, Any]] = {}
    for r in rows:
        key = (r["group"], r["path"], r["sim"], r["policy"])
        out.setdefault(key, {"group": key[0], "path": key[1], "sim": key[2], "policy": key[3],
                             "seeds": [], "success": [], "collision": []})
        out[key]["seeds"].append(r["seed"])
        out[key]["success"].append(r["success_rate"])
        out[key]["collision"].append(r["collision_rate"])
    return [{**g, "success_mean": float(np.mean(g["success"])), "success_std": seed_std(g["success"]),
             "collision_mean": float(np.mean(g["collision"]))} for g in out.values()]


def _pm(mean: float, std: float | None) -> str:
    return f"{mean:.3f}" + ("" if std is None else f" +- {std:.3f}")


def table(result: dict[str, Any]) -> str:
    """The Markdown: the group summary (mean +- sample std over seeds), then every evaluation."""
    lines = [f"# Fixed-path transfer: repulsive-trained policies on circle and concentric evaders, "
             f"3v3, evaluation seed {result['seed']}", "",
             f"Command: `{result['command']}`.", "",
             "Groups: " + "; ".join(f"`{k}` = {GROUPS[k][0]}" for k in result["groups"]) + ". "
             "Each checkpoint flies its trained task with only `evader_path` changed; `pursuit` is "
             "scripted pure pursuit on the same task.", "",
             "## Success rate, mean +- sample std over the seeds", "",
             "| group | policy | sim | seeds | " + " | ".join(PATHS) + " |",
             "|---|---|---|---|" + "---|" * len(PATHS)]
    summary = {(g["group"], g["policy"], g["sim"], g["path"]): g for g in result["summary"]}
    for group, policy, sim in dict.fromkeys((g["group"], g["policy"], g["sim"])
                                            for g in result["summary"]):
        cells = [summary.get((group, policy, sim, p)) for p in PATHS]
        seeds = max(len(c["seeds"]) for c in cells if c)
        text = ["-" if c is None else _pm(c["success_mean"], c["success_std"]) for c in cells]
        lines.append(f"| {group} | {policy} | {sim} | {seeds} | " + " | ".join(text) + " |")
    lines += ["", "## Every evaluation (95 % Wilson interval of the success rate)", "",
              "| group | seed | policy | path | sim | episodes | success | collision | timeout "
              "| crash | mean steps (successes) | tracking error (m) |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        steps = "-" if r["mean_steps_success"] is None else f"{r['mean_steps_success']:.1f}"
        lo, hi = r["success_wilson"]
        track = f"{r['mean_tracking_error']:.3f}" if "mean_tracking_error" in r else "-"
        lines.append(f"| {r['group']} | {'-' if r['seed'] is None else r['seed']} | {r['policy']} "
                     f"| {r['path']} | {r['sim']} | {r['episodes']} | {r['success_rate']:.3f} "
                     f"[{lo:.3f}, {hi:.3f}] | {r['collision_rate']:.3f} | {r['timeout_rate']:.3f} "
                     f"| {r['crash_rate']:.3f} | {steps} | {track} |")
    return "\n".join(lines) + "\n"


def parse_points(text: str, groups: Sequence[str]) -> list[tuple[str, int | None, str]]:
    """``GROUP:SEED:PATH,...`` (SEED ``-`` for the shipped policy) -> cells; ValueError else."""
    points = []
    for item in (s.strip() for s in text.split(",") if s.strip()):
        parts = item.split(":")
        seed = None if len(parts) == 3 and parts[1] == "-" else (
            int(parts[1]) if len(parts) == 3 and parts[1].isdigit() else "bad")
        if seed == "bad" or parts[0] not in groups or seed not in GROUPS[parts[0]][1] or (
                parts[2] not in PATHS):
            raise ValueError(f"--points-3d {item!r} is not GROUP:SEED:PATH of the chosen groups "
                             f"({', '.join(groups)}), seeds 0-2 or '-', paths {', '.join(PATHS)}")
        points.append((parts[0], seed, parts[2]))
    return points


def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[str], list]:
    """The arguments, the groups and the 3D cells (bad input: one line, exit code 2)."""
    p = argparse.ArgumentParser(prog="python -m mamtp.studies.fixed_path_transfer",
                                description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=500, help="2D episodes per evaluation")
    p.add_argument("--episodes-3d", type=int, default=20, help="MuJoCo episodes per 3D cell")
    p.add_argument("--groups", default=",".join(GROUPS), help="comma-separated groups")
    p.add_argument("--points-3d", default=DEFAULT_3D,
                   help="MuJoCo cells GROUP:SEED:PATH, comma-separated (empty: none)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--workers", type=int, default=2, help="MuJoCo worker processes")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="FIELD=VALUE",
                   help="a task field for every evaluation (repeatable; not evader_path)")
    p.add_argument("--out", default="results/fixed_path_transfer", help="output folder")
    args = p.parse_args(argv)
    if min(args.episodes, args.episodes_3d, args.workers) < 1 or args.seed < 0:
        p.error(f"--episodes {args.episodes} / --episodes-3d {args.episodes_3d} / --workers "
                f"{args.workers} / --seed {args.seed}: need counts >= 1, seed >= 0")
    groups = [g.strip() for g in args.groups.split(",") if g.strip()]
    bad = [g for g in groups if g not in GROUPS]
    if bad or not groups:
        p.error(f"--groups {args.groups!r}: expected some of {', '.join(GROUPS)}")
    if any(o.partition("=")[0].strip() == "evader_path" for o in args.overrides):
        p.error("--set evader_path is not allowed: the study sets it (repulsive, circle, concentric)")
    try:
        points = parse_points(args.points_3d, groups)
        for g in groups:  # every checkpoint exists and every task is valid before any episode
            for ck in GROUPS[g][1].values():
                if not (REPO / ck).exists():
                    raise ValueError(f"group {g}: checkpoint {ck!r} does not exist")
            resolve(next(iter(GROUPS[g][1].values())), None, "circle", args.overrides)
    except (ValueError, OSError) as exc:  # TaskError and CheckpointError are ValueErrors
        p.error(str(exc).splitlines()[0])
    return args, groups, points


def main(argv: Sequence[str] | None = None) -> int:
    args, groups, points = parse_args(argv)
    out = check_output_dir(args.out, "--out")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    rows = [*measure_2d(groups, args.episodes, args.seed, args.overrides),
            *measure_3d(points, args.episodes_3d, args.seed, args.overrides, args.workers)]
    result = {
        "command": shlex.join(["python", "-m", "mamtp.studies.fixed_path_transfer", *argv_list]),
        "seed": args.seed, "groups": groups,
        "checkpoints": {g: {str(k): v for k, v in GROUPS[g][1].items()} for g in groups},
        "summary": group_rows(rows), "rows": rows,
    }
    for name, text in (("transfer.json", json.dumps(nan_to_none(result), indent=2) + "\n"),
                       ("transfer.md", table(result))):
        print(f"wrote {write_text_atomic(out / name, text)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
