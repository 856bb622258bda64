"""Sim-to-sim comparison: the same policy on the same episode seeds in 2D and in MuJoCo (3D)."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import nan_to_none, run_episodes_2d_bar, summarize
from mamtp_mj.evaluation.intervals import episode_intervals, error_bars
from mamtp_mj.files import save_figure, write_text_atomic
from mamtp_mj.task import TaskConfig

COMPARED = ("success_rate", "mean_steps_success", "collision_rate", "timeout_rate", "crash_rate")


def compare(task: TaskConfig, policy: Callable, episodes: int, seed: int = 0,
            sensors: str = "rtk", progress: bool = False, safety: str | None = None
            ) -> dict[str, Any]:
    """``{"2d": eval JSON, "3d": eval JSON, "diff": 3d - 2d for the compared keys, "ci95":
    {"2d": ..., "3d": ...}}``, the last each figure's 95 % interval over the episodes
    (:func:`mamtp_mj.evaluation.intervals.episode_intervals`); MuJoCo with the safety filter
    ``safety`` (default :data:`mamtp_mj.sim3d.safety.DEFAULT`)."""
    from mamtp_mj.evaluation.eval3d import evaluate_3d_records, summary_3d
    from mamtp_mj.sim3d.quadrotors import SimConfig

    records_2d = run_episodes_2d_bar(task, policy, episodes, seed, progress=progress)
    sim = SimConfig() if safety is None else SimConfig(safety=safety)
    records_3d = evaluate_3d_records(task, policy, episodes, seed=seed, sensors=sensors,
                                     progress=progress, sim=sim)
    two, three = summarize(records_2d), summary_3d(records_3d, sim)
    diff = {}
    for key in COMPARED:
        a, b = two.get(key), three.get(key)
        diff[key] = None if a is None or b is None else b - a
    if two.get("mean_steps_success") and three.get("mean_steps_success"):
        diff["mean_steps_success_relative"] = (three["mean_steps_success"] /
                                               two["mean_steps_success"] - 1.0)
    return {"episodes": episodes, "seed": seed, "sensors": sensors, "safety": sim.safety,
            "2d": two, "3d": three, "diff": diff,
            "ci95": {"2d": episode_intervals(records_2d), "3d": episode_intervals(records_3d)}}


def table(result: dict[str, Any]) -> str:
    """The side-by-side text table, with each figure's 95 % interval over the episodes where
    the result has them."""
    ci = result.get("ci95")
    header = f"{'':<20}{'2D':>10}{'3D':>10}{'3D - 2D':>10}"
    lines = [header + (f"{'2D 95 %':>20}{'3D 95 %':>20}" if ci else "")]
    for key in COMPARED:
        cells = [result["2d"].get(key), result["3d"].get(key), result["diff"].get(key)]
        text = "".join(f"{'-':>10}" if v is None else f"{v:>10.3f}" for v in cells)
        for sim in ("2d", "3d") if ci else ():
            interval = ci[sim].get(key)
            text += f"{'-':>20}" if interval is None else f"{_interval(interval):>20}"
        lines.append(f"{key:<20}{text}")
    return "\n".join(lines)


def _interval(interval: list[float]) -> str:
    digits = 1 if max(abs(v) for v in interval) >= 10 else 3
    return f"[{interval[0]:.{digits}f}, {interval[1]:.{digits}f}]"


def write_json(result: dict[str, Any], path: str | Path) -> Path:
    """Write the result as JSON (atomically; NaN as null)."""
    return write_text_atomic(path, json.dumps(nan_to_none(result), indent=2))


def bar_chart(result: dict[str, Any], path: str | Path) -> Path:
    """PNG bar chart: rates side by side (left), mean steps of successes (right)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = [k for k in COMPARED if k != "mean_steps_success"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.6), gridspec_kw={"width_ratios": [3, 1]})
    x = np.arange(len(rates))
    for k, (sim, colour) in enumerate((("2d", "tab:blue"), ("3d", "tab:orange"))):
        values = [result[sim].get(r) or 0.0 for r in rates]
        ci = result.get("ci95", {}).get(sim, {})
        ax1.bar(x + (k - 0.5) * 0.38, values, 0.38, label=sim.upper(), color=colour,
                yerr=error_bars(values, [ci.get(r) for r in rates]), capsize=3)
        steps = result[sim].get("mean_steps_success") or 0.0
        ax2.bar(k, steps, 0.6, color=colour, capsize=3,
                yerr=error_bars([steps], [ci.get("mean_steps_success")]))
    ax1.set_xticks(x, [r.replace("_rate", "") for r in rates])
    ax1.set_ylim(0, 1.05)
    ax1.set_ylabel("rate")
    ax1.legend()
    ax2.set_xticks([0, 1], ["2D", "3D"])
    ax2.set_ylabel("mean steps (successes)")
    bars = ", bars: 95 % intervals" if "ci95" in result else ""
    safety = f", safety {result['safety']}" if "safety" in result else ""
    fig.suptitle(f"sim-to-sim, {result['episodes']} episodes, seed {result['seed']}, "
                 f"{result['sensors']} sensors{safety}{bars}")
    fig.tight_layout()
    return save_figure(fig, path, dpi=110)

