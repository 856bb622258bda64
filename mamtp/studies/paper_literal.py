"""The two readings of the paper's scale (docs/design.md §2) under scripted pure pursuit:
success and collision rates against the team size, 2D and a few MuJoCo points.

    python -m mamtp.studies.paper_literal [--episodes 200] [--episodes-3d 20] [--seed 0]
        [--points-3d READING:ALLOCATION:N,...] [--workers 2] [--out results/paper_literal]

Readings (:data:`READINGS`): ``project``, the default task (0.116 m per 0.1 s step);
``literal``, the ``paper_literal`` preset (0.116 R per 0.5 s step); ``literal-5.8``, the
default task with ``pursuer_speed = 5.8`` (the literal step at 0.1 s: in 2D the same episodes
as ``literal``, tests/sim2d/test_paper_literal.py). Every reading is flown with POLICY1 and
POLICY3 at relative speed 0.8 for n = 2, 3, 4, 6 (n v n) on the same seeded episodes in 2D;
the ``--points-3d`` cells also in MuJoCo (rtk sensors). Writes ``readings.json`` (every number,
the command) and ``readings.md`` under ``--out``, atomically.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections.abc import Sequence
from typing import Any

from mamtp_mj.evaluation.episodes import evaluate_2d, nan_to_none
from mamtp_mj.evaluation.intervals import wilson
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.files import check_output_dir, write_text_atomic
from mamtp_mj.task import TaskConfig, load_task

# reading -> (preset, --set overrides, what it is)
READINGS: dict[str, tuple[str, tuple[str, ...], str]] = {
    "project": ("default", (), "0.116 m per step: dt 0.1 s, 1.16 m/s, pi rad/s"),
    "literal": ("paper_literal", (), "0.116 R per step: dt 0.5 s, 1.16 m/s, pi/5 rad/s"),
    "literal-5.8": ("default", ("pursuer_speed=5.8",), "0.116 R per step at dt 0.1 s: 5.8 m/s"),
}
TEAMS = (2, 3, 4, 6)
ALLOCATIONS = ("policy1", "policy3")
RELATIVE_SPEED = 0.8
DEFAULT_3D = "literal:policy1:2,literal:policy1:3,literal:policy1:6,project:policy1:3,literal:policy3:3"
KEPT = ("success_rate", "collision_rate", "timeout_rate", "crash_rate", "mean_steps_success",
        "mean_steps")
KEPT_3D = ("mean_tracking_error", "mean_altitude_error")


def reading_task(reading: str, allocation: str, n: int) -> TaskConfig:
    """The task of one cell: the reading's preset, n v n, ``allocation``, relative speed 0.8."""
    if reading not in READINGS:
        raise ValueError(f"unknown reading {reading!r}; expected one of {', '.join(READINGS)}")
    preset, sets, _ = READINGS[reading]
    cell = (f"n_pursuers={n}", f"n_evaders={n}", f"allocation={allocation}",
            f"relative_speed={RELATIVE_SPEED}")
    return load_task(preset, [*sets, *cell])


def parse_points(text: str) -> list[tuple[str, str, int]]:
    """``READING:ALLOCATION:N,...`` -> cells (ValueError naming a bad one)."""
    points = []
    for item in (s.strip() for s in text.split(",") if s.strip()):
        parts = item.split(":")
        if len(parts) != 3 or not parts[2].isdigit():
            raise ValueError(f"--points-3d {item!r} is not READING:ALLOCATION:N (e.g. literal:policy1:3)")
        reading_task(parts[0], parts[1], int(parts[2]))  # refuses a bad reading or allocation
        points.append((parts[0], parts[1], int(parts[2])))
    return points


def row(reading: str, allocation: str, n: int, sim: str, result: dict[str, Any],
        keys: Sequence[str]) -> dict[str, Any]:
    """One table row: the cell, the kept numbers, Wilson intervals of success and collision."""
    eps = result["episodes"]
    return {"reading": reading, "allocation": allocation, "n": n, "sim": sim, "episodes": eps,
            **{k: result[k] for k in keys},
            "success_wilson": wilson(result["success_rate"] * eps, eps),
            "collision_wilson": wilson(result["collision_rate"] * eps, eps)}


def measure_2d(episodes: int, seed: int) -> list[dict[str, Any]]:
    """Every reading x allocation x team in 2D."""
    rows = []
    for reading in READINGS:
        for allocation in ALLOCATIONS:
            for n in TEAMS:
                task = reading_task(reading, allocation, n)
                result = evaluate_2d(task, pure_pursuit_policy(task), episodes, seed,
                                     num_envs=min(episodes, 500))
                rows.append(row(reading, allocation, n, "2d", result, KEPT))
    return rows


def measure_3d(points: Sequence[tuple[str, str, int]], episodes: int, seed: int,
               workers: int) -> list[dict[str, Any]]:
    """The ``points`` in MuJoCo (rtk sensors) on the 2D evaluation's episodes."""
    from mamtp_mj.evaluation.eval3d import evaluate_3d

    rows = []
    for reading, allocation, n in points:
        task = reading_task(reading, allocation, n)
        result = evaluate_3d(task, pure_pursuit_policy(task), episodes, seed, workers=workers)
        rows.append(row(reading, allocation, n, "3d", result, (*KEPT, *KEPT_3D)))
    return rows


def _interval(lo_hi: Sequence[float]) -> str:
    return f"[{lo_hi[0]:.3f}, {lo_hi[1]:.3f}]"


def table(result: dict[str, Any]) -> str:
    """The Markdown: one row per cell, success and collision with their Wilson intervals."""
    lines = [f"# The two readings of the paper's scale: scripted pure pursuit, n v n, relative "
             f"speed {RELATIVE_SPEED}, evaluation seed {result['seed']}", "",
             f"Command: `{result['command']}`.", "",
             "Readings: " + "; ".join(f"`{k}` = {v[2]}" for k, v in READINGS.items()) + ".", "",
             "Intervals: 95 % Wilson over the episodes. Tracking error: mean distance of a "
             "pursuer from its 2D command at the end of a policy step (m).", "",
             "| reading | allocation | n | sim | episodes | success | collision | timeout | crash "
             "| mean steps (successes) | tracking error |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in result["rows"]:
        steps = "-" if r["mean_steps_success"] is None else f"{r['mean_steps_success']:.1f}"
        track = f"{r['mean_tracking_error']:.3f}" if "mean_tracking_error" in r else "-"
        lines.append(
            f"| {r['reading']} | {r['allocation']} | {r['n']} | {r['sim']} | {r['episodes']} | "
            f"{r['success_rate']:.3f} {_interval(r['success_wilson'])} | "
            f"{r['collision_rate']:.3f} {_interval(r['collision_wilson'])} | "
            f"{r['timeout_rate']:.3f} | {r['crash_rate']:.3f} | {steps} | {track} |")
    return "\n".join(lines) + "\n"


def parse_args(argv: Sequence[str] | None) -> tuple[argparse.Namespace, list[tuple[str, str, int]]]:
    """The arguments and the 3D cells (bad input: one line, exit code 2)."""
    p = argparse.ArgumentParser(prog="python -m mamtp.studies.paper_literal",
                                description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=200, help="2D episodes per cell")
    p.add_argument("--episodes-3d", type=int, default=20, help="MuJoCo episodes per 3D cell")
    p.add_argument("--points-3d", default=DEFAULT_3D,
                   help="the MuJoCo cells, READING:ALLOCATION:N comma-separated (empty: none)")
    p.add_argument("--seed", type=int, default=0, help="evaluation seed")
    p.add_argument("--workers", type=int, default=2, help="MuJoCo worker processes")
    p.add_argument("--out", default="results/paper_literal", help="output folder")
    args = p.parse_args(argv)
    if min(args.episodes, args.episodes_3d, args.workers) < 1 or args.seed < 0:
        p.error(f"--episodes {args.episodes} / --episodes-3d {args.episodes_3d} / --workers "
                f"{args.workers} / --seed {args.seed}: need counts >= 1, seed >= 0")
    try:
        points = parse_points(args.points_3d)
    except ValueError as exc:
        p.error(str(exc).splitlines()[0])
    return args, points


def main(argv: Sequence[str] | None = None) -> int:
    args, points = parse_args(argv)
    out = check_output_dir(args.out, "--out")
    argv_list = list(sys.argv[1:] if argv is None else argv)
    result = {
        "command": shlex.join(["python", "-m", "mamtp.studies.paper_literal", *argv_list]),
        "seed": args.seed, "relative_speed": RELATIVE_SPEED, "policy": "scripted pure pursuit",
        "readings": {k: {"preset": v[0], "set": list(v[1]), "what": v[2]} for k, v in READINGS.items()},
        "rows": [*measure_2d(args.episodes, args.seed),
                 *measure_3d(points, args.episodes_3d, args.seed, args.workers)],
    }
    for name, text in (("readings.json", json.dumps(nan_to_none(result), indent=2) + "\n"),
                       ("readings.md", table(result))):
        print(f"wrote {write_text_atomic(out / name, text)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
