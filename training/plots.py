"""Learning curves like the paper's Figures 10 and 11, from a run's ``metrics.csv``.

Every curve is drawn against the ``episode`` column (evaluations are not evenly spaced: the
last one of a run, and the first after a resume, fall between the multiples of ``eval_every``),
with markers, so that a run with one evaluation still shows its points. The legend sits below
the axes, off the data.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

from mamtp_mj.files import save_figure


def read_metrics(path: str | Path) -> list[dict[str, float]]:
    """Rows of ``metrics.csv`` as floats (empty cells become NaN)."""
    with open(path, newline="") as fh:
        return [
            {k: float(v) if v not in ("", None) else float("nan") for k, v in row.items()}
            for row in csv.DictReader(fh)
        ]


def _by_episode(rows: list[dict[str, float]]) -> list[dict[str, float]]:
    """The rows in episode order, one per episode (the last written wins)."""
    keep = {r["episode"]: r for r in rows if not math.isnan(r["episode"])}
    return [keep[e] for e in sorted(keep)]


def _save(fig: Any, path: Path, handles: list, labels: list[str]) -> Path:
    ncol = min(len(labels), 3 if max(len(t) for t in labels) <= 16 else 2)
    fig.legend(handles, labels, loc="lower center", ncol=ncol, frameon=False, fontsize="small")
    rows = math.ceil(len(labels) / ncol)
    fig.tight_layout(rect=(0.0, 0.045 + 0.05 * rows, 1.0, 1.0))  # room for the legend below
    return save_figure(fig, path, dpi=100)


def plot_curves(metrics_path: str | Path, out_dir: str | Path, title: str = "") -> list[Path]:
    """Write ``returns.png`` (per-pursuer mean training return vs episode, Figure 10) and
    ``steps.png`` (mean steps of successful evaluation episodes and the evaluation success
    rate vs episode, Figure 11); returns their paths (none for a ``metrics.csv`` without rows)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = _by_episode(read_metrics(metrics_path))
    out = Path(out_dir)
    if not rows:
        return []
    ep = [r["episode"] for r in rows]
    line = {"marker": "o", "markersize": 4}
    pursuers = sorted(k for k in rows[0] if k.startswith("train_return_p"))
    fig, ax = plt.subplots(figsize=(6, 4.4))
    for key in pursuers:
        ax.plot(ep, [r[key] for r in rows], label=f"pursuer {key.rsplit('p', 1)[1]}", **line)
    ax.set_xlabel("episode")
    ax.set_ylabel("mean return (training episodes)")
    ax.set_title(title or "per-pursuer mean return")
    ax.grid(alpha=0.3)
    paths = [_save(fig, out / "returns.png", *ax.get_legend_handles_labels())]

    fig, ax = plt.subplots(figsize=(6, 4.4))
    ax.plot(ep, [r["mean_steps_success"] for r in rows], label="mean steps (evaluation successes)",
            **line)
    ax.plot(ep, [r["train_mean_steps"] for r in rows], label="mean steps (training)", alpha=0.6,
            **line)
    ax2 = ax.twinx()
    ax2.plot(ep, [r["success_rate"] for r in rows], "k--", label="evaluation success rate (right axis)",
             alpha=0.6, marker="s", markersize=4)
    ax2.set_ylim(0, 1.05)
    ax2.set_ylabel("evaluation success rate")
    ax.set_xlabel("episode")
    ax.set_ylabel("steps")
    ax.set_title(title or "mean steps")
    ax.grid(alpha=0.3)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    paths.append(_save(fig, out / "steps.png", h1 + h2, l1 + l2))
    return paths
