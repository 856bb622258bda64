"""A figure from a sweep folder's results: ``figN.json`` (the data), ``figN.md`` (the tables) and
``figN.png`` (the paper's layout: a success panel and a steps panel, and for Fig. 10 each
pursuer's return; error bars or bands = std over seeds; 2D solid, MuJoCo dashed).

``figN.json``: ``figure``, ``profile``, ``seeds``, ``commit``, ``x`` (``field`` and ``values``;
``episode`` for the curves over training) and ``series``, a list of ``{name, sim, <metric>:
{mean, std}}`` with ``mean`` and ``std`` lists aligned with ``x`` (None where nothing was
measured; for ``return_per_pursuer`` each item is a list over the pursuers). Learned points
are the final policies (``policy.pt``); the curves of Fig. 10 and 11 are the training's own
evaluations in 2D (``metrics.csv``) and its snapshots in MuJoCo. The scripted baselines are
evaluated once per cell: their std is 0.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

from mamtp.experiments.spec import Figure
from mamtp.sweep.records import latest, read_rows
from mamtp_mj.files import save_figure, write_text_atomic

METRICS = ("success_rate", "mean_steps_success", "collision_rate")
RETURN = "return_per_pursuer"
BASELINES = ("pursuit", "pn")
SIM_NAMES = {"2d": "2D model", "3d": "MuJoCo"}
COLORS = {"policy1": "tab:blue", "policy2": "tab:orange", "policy3": "tab:green",
          "policy3-sample": "tab:olive", "policy3-no": "tab:brown", "policy1-dao": "tab:cyan",
          "policy3-dao": "tab:red", "matd3": "tab:blue", "dao-matd3": "tab:red",
          "pursuit": "tab:gray", "pn": "black", "mamtp": "tab:purple", "ppo": "tab:pink"}
PANELS = {"success_rate": "success rate (fraction of episodes)",
          "mean_steps_success": "mean steps of successful episodes\n(policy steps of 0.1 s)",
          "collision_rate": "collision rate (fraction of episodes)",
          RETURN: "mean return of each pursuer (reward)"}


# ---- the data ----
def _mean_std(values: Iterable[Any]) -> tuple[Any, Any]:
    """Mean and population std of the finite values (None for none); elementwise for lists."""
    vals = [v for v in values if v is not None]
    if vals and isinstance(vals[0], list):
        pairs = [_mean_std(col) for col in zip(*vals, strict=False)]
        return [p[0] for p in pairs], [p[1] for p in pairs]
    vals = [float(v) for v in vals if math.isfinite(float(v))]
    if not vals:
        return None, None
    mean = sum(vals) / len(vals)
    return round(mean, 6), round(math.sqrt(sum((v - mean) ** 2 for v in vals) / len(vals)), 6)


def _metrics(figure: Figure) -> tuple[str, ...]:
    return (*METRICS, RETURN) if figure.returns else METRICS


def _value(report: dict[str, Any] | None, metric: str) -> Any:
    if not report:
        return None
    return report.get("per_pursuer_return" if metric == RETURN else metric)


def _entry(name: str, sim: str, figure: Figure, points: Sequence[Sequence[dict | None]]) -> dict:
    """A series entry: per metric, the mean and std over each x's reports."""
    entry: dict[str, Any] = {"name": name, "sim": sim}
    for metric in _metrics(figure):
        stats = [_mean_std(_value(r, metric) for r in reports) for reports in points]
        entry[metric] = {"mean": [s[0] for s in stats], "std": [s[1] for s in stats]}
    return entry


def _metrics_csv(path: Path) -> dict[int, dict[str, Any]]:
    """A run's ``metrics.csv`` as episode -> report-like metrics (per_pursuer_return a list)."""
    if not path.is_file():
        return {}
    out = {}
    with open(path, newline="") as fh:
        for row in csv.DictReader(fh):
            num = {k: (float(v) if v not in ("", None) else None) for k, v in row.items()}
            returns = [num[k] for k in sorted((k for k in row if k.startswith("return_p")),
                                              key=lambda k: int(k[len("return_p"):]))]
            out[int(num["episode"])] = {**{m: num.get(m) for m in METRICS},
                                        "per_pursuer_return": returns}
    return out


class Results:
    """A sweep folder's resolved cells and finished rows (``seeds``: only those)."""

    def __init__(self, folder: str | Path, seeds: Sequence[int] | None = None) -> None:
        self.folder = Path(folder)
        resolved = tomllib.loads((self.folder / "sweep.toml").read_text())
        self.settings = resolved.get("sweep", {})
        self.series = [s["name"] for s in resolved.get("series", [])]
        self.cells = {c["id"]: c for c in resolved.get("resolved", [])}
        rows = latest(read_rows(self.folder / "results.jsonl")).values()
        self.rows = [r for r in rows if r["status"] == "done" and r["cell"] in self.cells
                     and (seeds is None or r["seed"] in seeds)]

    def x_of(self, cell: str, x_field: str) -> Any:
        table, _, name = x_field.partition(".")
        return self.cells[cell][table][name]

    def rows_of(self, series: str) -> list[dict[str, Any]]:
        return [r for r in self.rows if self.cells[r["cell"]].get("series") == series]

    def baseline_rows(self, name: str) -> list[dict[str, Any]]:
        """One row per cell whose baselines include ``name`` (every seed shares them)."""
        by_cell = {r["cell"]: r for r in self.rows if name in r.get("baselines", {})}
        return list(by_cell.values())


def _grid_series(figure: Figure, res: Results, xs: list[Any]) -> list[dict[str, Any]]:
    sims = res.settings.get("evaluate", ["2d"])
    out = []
    for name in res.series:
        rows = res.rows_of(name)
        for sim in sims:
            points = [[r["eval"].get(sim) for r in rows if res.x_of(r["cell"], figure.x_field) == x]
                      for x in xs]
            out.append(_entry(name, sim, figure, points))
    for name in BASELINES:
        rows = res.baseline_rows(name)
        for sim in sims:
            points = [[r["baselines"][name].get(sim) for r in rows
                       if res.x_of(r["cell"], figure.x_field) == x] for x in xs]
            if any(points):
                out.append(_entry(name, sim, figure, points))
    return out


def _curve_reports(res: Results, row: dict[str, Any], sim: str) -> dict[int, dict[str, Any]]:
    """A run's evaluations over training, by nominal episode: an evaluation falls due at every
    multiple of ``eval_every`` but lands a few episodes later (environments finish together),
    so each is filed under the multiple it fell due at (the later one of a run, if two do)."""
    if sim == "2d":
        reports = _metrics_csv(res.folder / "runs" / row["cell"] / f"seed{row['seed']}" / "metrics.csv")
    else:
        reports = {int(ep): sims[sim] for ep, sims in row.get("snapshots", {}).items() if sim in sims}
    step = int(res.cells[row["cell"]].get("train", {}).get("eval_every") or 1)
    return {ep // step * step: reports[ep] for ep in sorted(reports)}


def _curve_series(figure: Figure, res: Results) -> tuple[list[int], list[dict[str, Any]]]:
    sims = ["2d", *(s for s in res.settings.get("snapshots", []) if s != "2d")]
    curves = {(name, sim): [_curve_reports(res, r, sim) for r in res.rows_of(name)]
              for name in res.series for sim in sims}
    xs = sorted({ep for runs in curves.values() for run in runs for ep in run})
    out = [_entry(name, sim, figure, [[run.get(x) for run in runs] for x in xs])
           for (name, sim), runs in curves.items()]
    for name in BASELINES:  # flat lines: evaluated once, on the sweep's episodes
        reports = [r["baselines"][name] for r in res.baseline_rows(name)]
        for sim in res.settings.get("evaluate", ["2d"]):
            if any(sim in rep for rep in reports):
                out.append(_entry(name, sim, figure, [[rep.get(sim) for rep in reports]] * len(xs)))
    return xs, out


def figure_data(figure: Figure, res: Results, meta: dict[str, Any]) -> dict[str, Any]:
    """The figure's JSON object from a sweep folder's results (``meta``: profile, commit)."""
    if figure.curves:
        xs, series = _curve_series(figure, res)
    else:
        xs = sorted({res.x_of(c, figure.x_field) for c in res.cells})
        series = _grid_series(figure, res, xs)
    return {"figure": figure.name, "profile": meta.get("profile"),
            "seeds": sorted({r["seed"] for r in res.rows}), "commit": meta.get("commit"),
            "x": {"field": figure.x_field, "values": xs}, "series": series}


# ---- the table ----
def _cell_text(mean: Any, std: Any) -> str:
    if mean is None:
        return "-"
    if isinstance(mean, list):
        return " / ".join(_cell_text(m, s) for m, s in zip(mean, std, strict=True))
    digits = 1 if abs(mean) >= 10 else 3
    return f"{mean:.{digits}f} ± {std:.{digits}f}"


def figure_markdown(figure: Figure, data: dict[str, Any], sensors: str) -> str:
    """``figN.md``: one table per metric, a row per (series, sim), a column per x."""
    xs = data["x"]["values"]
    seeds = ", ".join(map(str, data["seeds"])) or "none"
    lines = [f"# {figure.title}", "",
             f"Profile `{data['profile']}`, seeds {seeds}, commit `{data['commit']}`. Mean ± std "
             f"over the seeds (population std); x: {figure.x_label} (`{data['x']['field']}`). "
             f"`2d`: the 2D model; `3d`: MuJoCo ({sensors} sensors). The scripted baselines "
             "(pursuit, pn) are evaluated once per point (std 0). Written by `mamtp experiment "
             f"{figure.name}` (docs/experiments.md).", ""]
    for metric in _metrics(figure):
        lines += [f"## {metric}", "", "| series | sim | " + " | ".join(map(str, xs)) + " |",
                  "|---|---|" + "---|" * len(xs)]
        for s in data["series"]:
            cells = [_cell_text(m, d) for m, d in zip(s[metric]["mean"], s[metric]["std"],
                                                      strict=True)]
            lines.append(f"| {s['name']} | {s['sim']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


# ---- the plot ----
def _nan(values: Sequence[Any]) -> list[float]:
    return [math.nan if v is None else float(v) for v in values]


def _plot(ax: Any, figure: Figure, xs: list[Any], entry: dict[str, Any], metric: str) -> None:
    color = COLORS.get(entry["name"], "tab:gray")
    style = "-" if entry["sim"] == "2d" else "--"
    mean, std = entry[metric]["mean"], entry[metric]["std"]
    if metric == RETURN:  # one line per pursuer
        width = max((len(m) for m in mean if m), default=0)
        for i, marker in zip(range(width), "osv^<>Dph*", strict=False):
            column = [None if not m else m[i] for m in mean]
            ax.plot(xs, _nan(column), style, color=color, marker=marker, markersize=3, lw=1)
        return
    y, e = _nan(mean), _nan(std)
    if figure.curves:
        ax.plot(xs, y, style, color=color, lw=1.3)
        ax.fill_between(xs, [a - b for a, b in zip(y, e, strict=True)],
                        [a + b for a, b in zip(y, e, strict=True)], color=color, alpha=0.12, lw=0)
    else:
        ax.errorbar(xs, y, yerr=e, fmt=style, color=color, marker="o", markersize=4, capsize=3,
                    lw=1.3)


def draw_figure(figure: Figure, data: dict[str, Any], path: str | Path) -> Path:
    """``figN.png``: a success panel and a steps panel (and the returns for Fig. 10)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    panels = ["success_rate", "mean_steps_success", *([RETURN] if figure.returns else [])]
    xs = data["x"]["values"]
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels) + 2.0, 4.0),
                             layout="constrained")
    for ax, metric in zip(axes, panels, strict=True):
        for entry in data["series"]:
            _plot(ax, figure, xs, entry, metric)
        ax.set_xlabel(figure.x_label)
        ax.set_ylabel(PANELS[metric])
        ax.grid(alpha=0.3)
        if xs:
            pad = 0.05 * ((xs[-1] - xs[0]) or 1)
            ax.set_xlim(xs[0] - pad, xs[-1] + pad)
        if xs and not figure.curves:
            ax.set_xticks(xs)
    axes[0].set_ylim(-0.03, 1.03)
    axes[1].set_ylim(bottom=0)
    names = list(dict.fromkeys(s["name"] for s in data["series"]))
    handles = [Line2D([], [], color=COLORS.get(n, "tab:gray"), lw=2, label=n) for n in names]
    handles += [Line2D([], [], color="0.3", ls=ls, label=SIM_NAMES[sim])
                for sim, ls in (("2d", "-"), ("3d", "--"))]
    fig.legend(handles=handles, loc="outside right upper", fontsize=8)
    seeds = ", ".join(map(str, data["seeds"])) or "none"
    fig.suptitle(f"{figure.title} (profile {data['profile']}, seeds {seeds})", fontsize=10)
    return save_figure(fig, path, dpi=100)


def write_figure(figure: Figure, folder: str | Path, out: str | Path, meta: dict[str, Any],
                 seeds: Sequence[int] | None = None) -> list[Path]:
    """``figN.json``, ``figN.md`` and ``figN.png`` in ``out`` from the sweep folder ``folder``."""
    out = Path(out)
    res = Results(folder, seeds)
    data = figure_data(figure, res, meta)
    paths = [out / f"{figure.name}.{ext}" for ext in ("json", "md", "png")]
    write_text_atomic(paths[0], json.dumps(data, indent=1) + "\n")
    write_text_atomic(paths[1], figure_markdown(figure, data, res.settings.get("sensors", "rtk")))
    draw_figure(figure, data, paths[2])
    return paths
