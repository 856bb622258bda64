"""Full-rate turns in 2D beside the MuJoCo flight (docs/results.md, Fig. 8's remaining misses):
for every committed policy of a figure's sweep, the share of its 2D pursuer-steps commanded at
the full turn rate, beside what its re-evaluated MuJoCo rows say of the flight (the quads'
distance from their 2D reference, the steps of the successes against 2D, the collisions per
1,000 policy steps flown).

    python -m mamtp.studies.turn_share [--sweep results/experiments/sweeps/fig8]
        [--reevaluations 3d-100-rtk-cbf100,3d-100-rtk-off] [--episodes 20] [--seed 4041]
        [--out results/turn_share]

2D only: the MuJoCo side is read from the committed rows, nothing is flown. Writes
``turn_share.json`` and ``turn_share.md`` under ``--out``, atomically.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import episode_seed, nan_to_none
from mamtp_mj.files import check_output_dir, write_text_atomic

FULL_TURN = 0.9  # |action| at or above this share of the full turn rate counts as a full-rate turn
SCRIPTED = ("pursuit", "pn")


def full_turn_share(actions: np.ndarray, threshold: float = FULL_TURN) -> float:
    """The share of the entries of ``actions`` (turn commands in [-1, 1]) with |a| >= threshold."""
    a = np.asarray(actions, dtype=float)
    return float((np.abs(a) >= threshold).mean()) if a.size else float("nan")


def share_2d(policy: Any, task: Any, episodes: int, seed: int) -> float:
    """The full-turn share of ``policy`` over ``episodes`` 2D episodes of evaluation seed ``seed``."""
    from mamtp.studies.tail_chase import record
    from mamtp_mj.sim2d.pursuit2d import Pursuit2D

    seeds = [episode_seed(seed, e) for e in range(episodes)]
    traces = record(Pursuit2D(task, num_envs=episodes, auto_reset=False), policy, seeds)
    return full_turn_share(np.concatenate([t["action"] for t in traces]))


def flight(row3: dict[str, Any], steps_2d: float) -> dict[str, float]:
    """What a MuJoCo summary says of the flight: tracking error (m), steps of the successes over
    2D's (relative), collisions per 1,000 policy steps flown."""
    flown = row3["mean_steps"] * row3["episodes"]
    return {"tracking_error": row3["mean_tracking_error"],
            "steps_gap": row3["mean_steps_success"] / steps_2d - 1.0,
            "collisions_per_1000_steps": 1000.0 * row3["collision_rate"] * row3["episodes"] / flown}


def _rows(path: Path) -> dict[tuple[str, int], dict[str, Any]]:
    from mamtp.sweep.records import latest, read_rows

    return latest(read_rows(path))


def units(sweep: Path, tags: Sequence[str], episodes: int, seed: int) -> list[dict[str, Any]]:
    """One record per learned unit, and per scripted baseline of each cell that has them."""
    from mamtp.cli import resolve_policy

    own = _rows(sweep / "results.jsonl")
    again = {tag: _rows(sweep / "reevaluations" / tag / "results.jsonl") for tag in tags}
    out, seen = [], set()
    for (cell, s), row in sorted(own.items()):
        policy, task, _ = resolve_policy(None, str(sweep / "runs" / cell / f"seed{s}" / "policy.pt"),
                                         None, [])
        rec = {"series": row["series"], "n": task.n_pursuers, "seed": s,
               "full_turn_share": share_2d(policy, task, episodes, seed)}
        steps2 = row["eval"]["2d"]["mean_steps_success"]
        rec.update({tag: flight(rows[cell, s]["eval"]["3d"], steps2) for tag, rows in again.items()
                    if (cell, s) in rows})
        out.append(rec)
        if row.get("baselines") and cell not in seen:
            seen.add(cell)
            out += [_baseline(sweep, cell, name, row["baselines"][name], task, tags, episodes, seed)
                    for name in SCRIPTED if name in row["baselines"]]
    return out


def _baseline(sweep: Path, cell: str, name: str, own: dict[str, Any], task: Any,
              tags: Sequence[str], episodes: int, seed: int) -> dict[str, Any]:
    """The record of the scripted baseline ``name`` of ``cell`` (its sweep row's ``own``)."""
    from mamtp_mj.evaluation.scripted import scripted_policy

    rec: dict[str, Any] = {"series": name, "n": task.n_pursuers, "seed": None,
                           "full_turn_share": share_2d(*scripted_policy(name, task), episodes, seed)}
    for tag in tags:
        cache = sweep / "reevaluations" / tag / "baselines" / f"{cell}.json"
        if cache.is_file():
            rec[tag] = flight(json.loads(cache.read_text())[name]["3d"], own["2d"]["mean_steps_success"])
    return rec


def summarize(records: Sequence[dict[str, Any]], tags: Sequence[str]) -> list[dict[str, Any]]:
    """Per series: the mean over its units of every figure."""
    groups: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for r in records:
        groups[r["series"]].append(r)
    out = []
    for series, rs in groups.items():
        entry: dict[str, Any] = {"series": series, "units": len(rs),
                                 "full_turn_share": float(np.mean([r["full_turn_share"] for r in rs]))}
        for tag in tags:
            have = [r[tag] for r in rs if tag in r]
            entry[tag] = {k: float(np.mean([h[k] for h in have])) for k in have[0]} if have else None
        out.append(entry)
    return out


def table(result: dict[str, Any]) -> str:
    """The per-series summary as a markdown table."""
    tags = result["reevaluations"]
    head = "| series | units | 2D full-turn share | " + " | ".join(
        f"{t}: tracking error (m) / steps gap / collisions per 1,000 steps" for t in tags) + " |"
    lines = [f"# Full-rate turns in 2D and the MuJoCo flight\n\n`{result['command']}`\n", head,
             "|" + "---|" * (3 + len(tags))]
    for s in result["series"]:
        cells = [("-" if s[t] is None else f"{s[t]['tracking_error']:.3f} / "
                  f"{100 * s[t]['steps_gap']:+.1f} % / {s[t]['collisions_per_1000_steps']:.3f}")
                 for t in tags]
        lines.append(f"| {s['series']} | {s['units']} | {s['full_turn_share']:.2f} | "
                     + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def parse_args(argv: Sequence[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m mamtp.studies.turn_share",
                                description=__doc__.splitlines()[0])
    p.add_argument("--sweep", default="results/experiments/sweeps/fig8", help="a sweep folder")
    p.add_argument("--reevaluations", default="3d-100-rtk-cbf100,3d-100-rtk-off",
                   help="re-evaluation tags of the sweep, comma-separated")
    p.add_argument("--episodes", type=int, default=20, help="2D episodes per policy")
    p.add_argument("--seed", type=int, default=4041, help="2D evaluation seed")
    p.add_argument("--out", default="results/turn_share", help="output folder")
    args = p.parse_args(argv)
    if args.episodes < 1 or args.seed < 0:
        p.error(f"--episodes {args.episodes} / --seed {args.seed}: need episodes >= 1, seed >= 0")
    sweep = Path(args.sweep)
    if not (sweep / "results.jsonl").is_file():
        p.error(f"--sweep {args.sweep!r}: no results.jsonl there")
    args.tags = [t for t in args.reevaluations.split(",") if t]
    for tag in args.tags:
        if not (sweep / "reevaluations" / tag / "results.jsonl").is_file():
            p.error(f"--reevaluations {tag!r}: no rows in {sweep / 'reevaluations' / tag}")
    return args


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    out = check_output_dir(args.out, "--out")
    records = units(Path(args.sweep), args.tags, args.episodes, args.seed)
    result = {"command": shlex.join(["python", "-m", "mamtp.studies.turn_share",
                                     *(sys.argv[1:] if argv is None else argv)]),
              "full_turn": FULL_TURN, "episodes": args.episodes, "seed": args.seed,
              "reevaluations": args.tags, "series": summarize(records, args.tags), "units": records}
    for path in (write_text_atomic(out / "turn_share.json", json.dumps(nan_to_none(result), indent=1) + "\n"),
                 write_text_atomic(out / "turn_share.md", table(result))):
        print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
