"""Training-side remedies for the MuJoCo timeouts at relative speed 1.0: the 3D - 2D gap of
each series of a finished remedy sweep against its baseline (docs/pursuit3d.md, "Tail chases
at relative speed 1.0").

    python -m mamtp.studies.remedy results/remedy_v1.0 [--baseline matd3]

Reads ``DIR/results.jsonl`` (the sweep ``remedy_v1.0``: every series on the same fresh seeds,
each final policy evaluated on the same 2D and MuJoCo episodes; its config,
``9704d35:configs/sweeps/remedy_v1.0.toml``, sets the lagged 2D model's options, removed since:
it is reproducible from commit 9704d35, ``git checkout 9704d35``) and writes
``DIR/remedy.json`` and ``DIR/remedy.md``: per series its 2D and 3D success and timeout rates
(mean, sample std over the seeds, the seeds' 95 % t interval, the pooled episodes' 95 % Wilson
interval) and the gap 3D - 2D in success (per seed, then the same statistics).

The goal, for each candidate against the baseline: **the gap halved** (the candidate's mean
gap at least half the baseline's way back to 0: gap_c >= gap_b / 2) **with its 2D success
within 0.02** of the baseline's. A candidate *meets* it where both hold on the means and the
gap's improvement over the baseline exceeds both the seeds' and the episodes' spread (the
rule of docs/experiments.md, "Verdicts": the two gaps' t intervals over the seeds do not
overlap, nor do the two 3D successes' Wilson intervals over the pooled episodes); it *misses*
where a mean fails; otherwise the seeds and episodes cannot tell (*unresolved*).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from mamtp.experiments.stats import point_stats, t_interval
from mamtp.sweep.records import latest, read_rows
from mamtp_mj.files import write_text_atomic

METRICS = ("success_rate", "timeout_rate", "collision_rate")
TWO_D_SLACK = 0.02  # the candidate's 2D success may fall at most this far below the baseline's


def series_table(rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per series: ``seeds``, per sim and metric the point statistics, and ``gap`` (3D - 2D
    success per seed, and their statistics)."""
    by: dict[str, list[dict[str, Any]]] = {}
    for r in rows:
        if r.get("status") == "done" and {"2d", "3d"} <= set(r.get("eval") or {}):
            by.setdefault(r["series"], []).append(r)
    out = {}
    for name, rs in by.items():
        rs = sorted(rs, key=lambda r: r["seed"])
        entry: dict[str, Any] = {"seeds": [r["seed"] for r in rs]}
        for sim in ("2d", "3d"):
            reports = [r["eval"][sim] for r in rs]
            entry[sim] = {m: point_stats([rep[m] for rep in reports],
                                         [rep["episodes"] for rep in reports], rate=True)
                          for m in METRICS}
            entry[sim]["episodes_per_seed"] = [rep["episodes"] for rep in reports]
        gaps = [r["eval"]["3d"]["success_rate"] - r["eval"]["2d"]["success_rate"] for r in rs]
        entry["gap"] = {"per_seed": [round(g, 4) for g in gaps],
                        **point_stats(gaps, [None] * len(gaps), rate=False)}
        out[name] = entry
    return out


def verdict(candidate: dict[str, Any], baseline: dict[str, Any]) -> str:
    """``meets``, ``misses`` or ``unresolved`` (the module's rule)."""
    gap_c, gap_b = candidate["gap"]["mean"], baseline["gap"]["mean"]
    two_d = candidate["2d"]["success_rate"]["mean"] >= (
        baseline["2d"]["success_rate"]["mean"] - TWO_D_SLACK)
    if gap_c < gap_b / 2 or not two_d:
        return "misses"
    ic = t_interval(candidate["gap"]["per_seed"])
    ib = t_interval(baseline["gap"]["per_seed"])
    seeds_apart = ic is not None and ib is not None and ic[0] > ib[1]
    wc = candidate["3d"]["success_rate"]["wilson95"]
    wb = baseline["3d"]["success_rate"]["wilson95"]
    episodes_apart = wc is not None and wb is not None and wc[0] > wb[1]
    return "meets" if seeds_apart and episodes_apart else "unresolved"


def _cell(stats: dict[str, Any]) -> str:
    ci = stats.get("ci95")
    w = stats.get("wilson95")
    text = f"{stats['mean']:.3f} ± {stats['std']:.3f}" if stats.get("std") is not None \
        else f"{stats['mean']:.3f}"
    if ci:
        text += f" [{ci[0]:.3f}, {ci[1]:.3f}]"
    if w:
        text += f" W[{w[0]:.3f}, {w[1]:.3f}]"
    return text


def markdown(table: dict[str, dict[str, Any]], baseline: str, verdicts: dict[str, str]) -> str:
    lines = [f"# Remedies for the timeouts at relative speed 1.0 (baseline `{baseline}`)", "",
             "mean ± sample std over the seeds [the seeds' 95 % t interval] W[the pooled "
             "episodes' 95 % Wilson interval]; gap = 3D - 2D success, per seed. Rule: "
             "`mamtp/studies/remedy.py`.", "",
             "| series | 2D success | 3D success | 3D timeout | 3D collision | gap 3D - 2D | "
             "gap per seed | verdict |", "|---|---|---|---|---|---|---|---|"]
    for name, e in table.items():
        gap = e["gap"]
        lines.append(
            f"| {name} | {_cell(e['2d']['success_rate'])} | {_cell(e['3d']['success_rate'])} | "
            f"{_cell(e['3d']['timeout_rate'])} | {_cell(e['3d']['collision_rate'])} | "
            f"{_cell(gap)} | {', '.join(f'{g:+.2f}' for g in gap['per_seed'])} | "
            f"{verdicts.get(name, 'baseline')} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m mamtp.studies.remedy", description=__doc__.split("\n")[0])
    p.add_argument("folder", help="a finished remedy sweep folder (results.jsonl)")
    p.add_argument("--baseline", default="matd3", help="the baseline series (default matd3)")
    args = p.parse_args(argv)
    folder = Path(args.folder)
    rows = list(latest(read_rows(folder / "results.jsonl")).values())
    table = series_table(rows)
    if args.baseline not in table:
        raise SystemExit(f"--baseline {args.baseline!r}: no finished series of that name in "
                         f"{folder} (finished: {', '.join(table) or 'none'})")
    verdicts = {name: verdict(e, table[args.baseline]) for name, e in table.items()
                if name != args.baseline}
    result = {"command": f"python -m mamtp.studies.remedy {folder} --baseline {args.baseline}",
              "baseline": args.baseline, "two_d_slack": TWO_D_SLACK, "series": table,
              "verdicts": verdicts}
    write_text_atomic(folder / "remedy.json", json.dumps(result, indent=1) + "\n")
    write_text_atomic(folder / "remedy.md", markdown(table, args.baseline, verdicts))
    print(markdown(table, args.baseline, verdicts))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
