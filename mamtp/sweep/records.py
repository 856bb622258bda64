"""A sweep's results: one row per unit in ``results.jsonl``, flattened in ``results.csv``, and a
``summary.md`` of mean +- std over the seeds of each cell.

``results.jsonl`` is the record: a unit's line is written when the unit ends (the file is
rewritten atomically, so a killed driver never leaves half a line). A unit with a ``done``
line is finished: a rerun skips it; a ``failed`` line is retried by a rerun.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from mamtp_mj.files import write_text_atomic

METRICS = ("success_rate", "mean_steps_success", "collision_rate", "timeout_rate", "crash_rate")


def read_rows(path: str | Path) -> list[dict[str, Any]]:
    """The rows of a ``results.jsonl`` (none when it does not exist)."""
    path = Path(path)
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def latest(rows: Iterable[dict[str, Any]]) -> dict[tuple[str, int], dict[str, Any]]:
    """The last row of each (cell, seed)."""
    return {(r["cell"], int(r["seed"])): r for r in rows}


def write_rows(path: str | Path, rows: Sequence[dict[str, Any]]) -> None:
    """Rewrite ``results.jsonl`` with ``rows`` (atomically)."""
    write_text_atomic(path, "".join(json.dumps(r, default=str) + "\n" for r in rows))


def flatten(row: dict[str, Any]) -> dict[str, Any]:
    """One CSV row: cell, series, seed, status, wall_s, error, the grid fields, and every metric of
    every evaluation (``eval.2d.success_rate``, ``baselines.pn.3d.mean_steps_success``, ...)."""
    flat: dict[str, Any] = {k: row.get(k) for k in ("cell", "series", "seed", "status", "wall_s",
                                                    "error")}
    flat.update({f"field.{k}": v for k, v in row.get("fields", {}).items()})
    sources = [("eval", row.get("eval", {})), ("eval_best", row.get("eval_best", {}))]
    sources += [(f"baselines.{name}", sims) for name, sims in row.get("baselines", {}).items()]
    for prefix, sims in sources:
        for sim, report in sims.items():
            for metric in METRICS:
                flat[f"{prefix}.{sim}.{metric}"] = report.get(metric)
    return flat


def write_csv(path: str | Path, rows: Sequence[dict[str, Any]]) -> None:
    """``results.csv``: :func:`flatten` of every row, columns in first-seen order."""
    flat = [flatten(r) for r in rows]
    columns = list(dict.fromkeys(k for f in flat for k in f))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=columns)
    writer.writeheader()
    writer.writerows(flat)
    write_text_atomic(path, buf.getvalue())


def _mean_std(values: Sequence[float | None]) -> str:
    vals = [v for v in values if v is not None and math.isfinite(v)]
    if not vals:
        return "-"
    mean = sum(vals) / len(vals)
    std = math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals))
    return f"{mean:.3f} +- {std:.3f}" if len(vals) > 1 else f"{mean:.3f}"


def summary_markdown(name: str, cells: Sequence[str], rows: Sequence[dict[str, Any]]) -> str:
    """Mean +- std over seeds per cell and evaluation (final policy, best policy, baselines),
    then the failed units with their errors."""
    by_cell: dict[str, list[dict[str, Any]]] = {c: [] for c in cells}
    for row in rows:
        by_cell.setdefault(row["cell"], []).append(row)
    lines = [f"# Sweep {name}", "", "Mean +- std over the seeds that finished (population std).", "",
             "| cell | policy | sim | seeds | " + " | ".join(METRICS) + " |",
             "|---" * (4 + len(METRICS)) + "|"]
    for cell, cell_rows in by_cell.items():
        done = [r for r in cell_rows if r["status"] == "done"]
        if not done:
            continue
        groups = [("final", [r.get("eval", {}) for r in done]),
                  ("best", [r.get("eval_best", {}) for r in done])]
        for baseline in done[0].get("baselines", {}):
            groups.append((baseline, [r["baselines"][baseline] for r in done[:1]]))
        for label, sims_list in groups:
            for sim in sims_list[0] if sims_list else ():
                reports = [s[sim] for s in sims_list if sim in s]
                cells_text = [_mean_std([rep.get(m) for rep in reports]) for m in METRICS]
                lines.append(f"| {cell} | {label} | {sim} | {len(reports)} | "
                             + " | ".join(cells_text) + " |")
    failed = [r for r in rows if r["status"] != "done"]
    lines += ["", f"## Failed units: {len(failed)}", ""]
    lines += [f"- {r['cell']} seed {r['seed']}: {r.get('error')}" for r in failed] or ["None."]
    return "\n".join(lines) + "\n"


def write_outputs(out: str | Path, name: str, cells: Sequence[str],
                  rows: Sequence[dict[str, Any]]) -> None:
    """``results.jsonl``, ``results.csv`` and ``summary.md`` of the rows so far."""
    out = Path(out)
    write_rows(out / "results.jsonl", rows)
    write_csv(out / "results.csv", rows)
    write_text_atomic(out / "summary.md", summary_markdown(name, cells, rows))
