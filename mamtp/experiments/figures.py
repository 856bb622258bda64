"""A figure from a sweep folder's results: ``figN.json`` (the data), ``figN.md`` (the tables) and
``figN.png`` (the paper's layout: a success panel and a steps panel, and for Fig. 10 each
pursuer's return; error bars or bands = the seeds' 95 % t interval, behind them for the rates
the pooled episodes' 95 % Wilson interval; 2D solid, MuJoCo dashed).

``figN.json``: ``figure``, ``profile``, ``seeds``, ``commit``, ``x`` (``field`` and ``values``;
``episode`` for the curves over training), ``series``, a list of ``{name, sim, n_episodes,
<metric>: {mean, std, ci95, n_seeds[, wilson95]}}`` with lists aligned with ``x`` (None where
nothing was measured; :mod:`mamtp.experiments.stats`), ``dao_engaged_fraction`` (per DAO cell,
:mod:`mamtp.experiments.dao`), ``verdicts`` (:mod:`mamtp.experiments.verdicts`) and, for a
re-evaluation, ``reevaluation``, ``gap_3d_2d``, ``transfer_targets`` (:mod:`mamtp.experiments.targets`)
and (a curve figure) ``final``. Learned points
are the final policies (``policy.pt``); the curves of Fig. 10 and 11 are the training's own evaluations in 2D
(``metrics.csv``) and its snapshots in MuJoCo. The scripted baselines are evaluated once per
cell: their std is 0.
"""

from __future__ import annotations

import csv
import json
import math
import tomllib
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from typing import Any

from mamtp.experiments.dao import cell_fractions
from mamtp.experiments.spec import Figure
from mamtp.experiments.stats import RATES, list_stats, point_stats
from mamtp.experiments.targets import (
    CLOSE_SPEEDS,
    COLLISION_MARGIN,
    STEPS_TOLERANCE,
    SUCCESS_TOLERANCE,
    TRANSFERRED_SUCCESS,
    transfer_targets,
)
from mamtp.experiments.verdicts import at, compare, is_rate
from mamtp.sweep.records import latest, read_rows
from mamtp_mj.evaluation.intervals import error_bars
from mamtp_mj.files import save_figure, write_text_atomic

METRICS = ("success_rate", "mean_steps_success", "collision_rate", "timeout_rate")
RETURN = "return_per_pursuer"
BASELINES = ("pursuit", "pn")
SIM_NAMES = {"2d": "2D model", "3d": "MuJoCo"}
COLORS = {"policy1": "tab:blue", "policy2": "tab:orange", "policy3": "tab:green",
          "policy3-sample": "tab:olive", "policy3-no": "tab:brown", "policy1-dao": "tab:cyan",
          "policy3-dao": "tab:red", "matd3": "tab:blue", "dao-matd3": "tab:red",
          "pursuit": "tab:gray", "pn": "black", "mamtp": "tab:purple", "ppo": "tab:pink"}
# the sweep series a curve figure (Fig. 10, 11) draws, under its name there: its own sweep's
# (fig10_11) and the paper profile's (paper_3v3_v1.0: POLICY3 with MATD3 and with DAO-MATD3)
CURVE_SERIES = {"matd3": "matd3", "dao-matd3": "dao-matd3", "mamtp": "mamtp",
                "policy3": "matd3", "policy3-dao": "dao-matd3"}
# the pairs the verdict rule is applied to, where a figure has both (first: the claimed better)
VERDICT_PAIRS = (("dao-matd3", "matd3"), ("policy3-dao", "policy3"), ("policy1-dao", "policy1"),
                 ("policy3", "policy1"), ("policy3", "policy2"), ("mamtp", "policy3"))
VERDICT_METRICS = ("success_rate", "mean_steps_success")
CALLS = {1: ">", -1: "<", 0: "~", None: "?"}
PANELS = {"success_rate": "success rate (fraction of episodes)",
          "mean_steps_success": "mean steps of successful episodes\n(policy steps of 0.1 s)",
          "collision_rate": "collision rate (fraction of episodes)",
          RETURN: "mean return of each pursuer (reward)"}


# ---- the data ----
def _metrics(figure: Figure) -> tuple[str, ...]:
    return (*METRICS, RETURN) if figure.returns else METRICS


def _value(report: dict[str, Any] | None, metric: str) -> Any:
    if not report:
        return None
    return report.get("per_pursuer_return" if metric == RETURN else metric)


def _stats(reports: Sequence[dict | None], metric: str, once: bool) -> dict[str, Any]:
    """One point's statistics of ``metric`` over its reports (one per seed; ``once``: a
    baseline's one report), :mod:`mamtp.experiments.stats`."""
    values = [_value(r, metric) for r in reports]
    if metric == RETURN:
        return list_stats(values, once)
    return point_stats(values, [r.get("episodes") if r else None for r in reports],
                       rate=metric in RATES, once=once)


def _entry(name: str, sim: str, figure: Figure, points: Sequence[Sequence[dict | None]],
           once: bool = False, source: str | None = None) -> dict:
    """A series entry: per metric and x the statistics over that x's reports (lists aligned
    with x), and the episodes each seed's report (and all of them) counted."""
    entry: dict[str, Any] = {"name": name, "sim": sim}
    if source is not None and source != name:
        entry["source"] = source  # the sweep series it is drawn from
    per_seed = [[int(r["episodes"]) if r and r.get("episodes") is not None else None
                 for r in reports] for reports in points]
    entry["n_episodes"] = {"per_seed": per_seed,
                           "total": [sum(e for e in eps if e is not None) for eps in per_seed]}
    for metric in _metrics(figure):
        stats = [_stats(reports, metric, once) for reports in points]
        entry[metric] = {key: [s[key] for s in stats] for key in stats[0]} if stats else {
            "mean": [], "std": [], "ci95": [], "n_seeds": []}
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

    def __init__(self, folder: str | Path, seeds: Sequence[int] | None = None,
                 rows_of: Callable[[list[dict[str, Any]]], list[dict[str, Any]]] | None = None
                 ) -> None:
        """``rows_of``: what becomes of the finished rows (a re-evaluation's overlay)."""
        self.folder = Path(folder)
        resolved = tomllib.loads((self.folder / "sweep.toml").read_text())
        self.settings = resolved.get("sweep", {})
        self.series = [s["name"] for s in resolved.get("series", [])]
        self.cells = {c["id"]: c for c in resolved.get("resolved", [])}
        rows = latest(read_rows(self.folder / "results.jsonl")).values()
        self.rows = [r for r in rows if r["status"] == "done" and r["cell"] in self.cells
                     and (seeds is None or r["seed"] in seeds)]
        if rows_of is not None:
            self.rows = rows_of(self.rows)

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
                out.append(_entry(name, sim, figure, points, once=True))
    return out


def _curve_reports(res: Results, row: dict[str, Any], sim: str) -> dict[int, dict[str, Any]]:
    """A run's evaluations over training, by nominal episode: an evaluation falls due at every
    multiple of ``eval_every`` but lands a few episodes later (environments finish together),
    so each is filed under the multiple it fell due at (the later one of a run, if two do)."""
    train = res.cells[row["cell"]].get("train", {})
    if sim == "2d":
        reports = _metrics_csv(res.folder / "runs" / row["cell"] / f"seed{row['seed']}" / "metrics.csv")
        for report in reports.values():  # the training's evaluations: eval_episodes each
            report.setdefault("episodes", train.get("eval_episodes"))
    else:
        reports = {int(ep): sims[sim] for ep, sims in row.get("snapshots", {}).items() if sim in sims}
    step = int(train.get("eval_every") or 1)
    return {ep // step * step: reports[ep] for ep in sorted(reports)}


def _curve_series(figure: Figure, res: Results) -> tuple[list[int], list[dict[str, Any]]]:
    sims = ["2d", *(s for s in res.settings.get("snapshots", []) if s != "2d")]
    drawn = {name: CURVE_SERIES[name] for name in res.series if name in CURVE_SERIES}
    curves = {(name, sim): [_curve_reports(res, r, sim) for r in res.rows_of(name)]
              for name in drawn for sim in sims}
    xs = sorted({ep for runs in curves.values() for run in runs for ep in run})
    out = [_entry(drawn[name], sim, figure, [[run.get(x) for run in runs] for x in xs],
                  source=name) for (name, sim), runs in curves.items()]
    for name in BASELINES:  # flat lines: evaluated once, on the sweep's episodes
        reports = [r["baselines"][name] for r in res.baseline_rows(name)]
        for sim in res.settings.get("evaluate", ["2d"]):
            if any(sim in rep for rep in reports):
                out.append(_entry(name, sim, figure, [[rep.get(sim) for rep in reports]] * len(xs),
                                  once=True))
    return xs, out


def _verdicts(figure: Figure, series: list[dict[str, Any]], n_x: int) -> list[dict[str, Any]]:
    """The verdict rule (:mod:`mamtp.experiments.verdicts`) on each pair of
    :data:`VERDICT_PAIRS` present, per sim and metric of :data:`VERDICT_METRICS`: a call per x,
    ``>`` / ``<`` (the first higher / lower), ``~`` (not called) or ``?`` (not enough data)."""
    by = {(s["name"], s["sim"]): s for s in series}
    out = []
    for a, b in VERDICT_PAIRS:
        for sim in ("2d", "3d"):
            if (a, sim) not in by or (b, sim) not in by:
                continue
            for metric in VERDICT_METRICS:
                calls = [compare(at(by[a, sim], metric, k), at(by[b, sim], metric, k),
                                 is_rate(metric)) for k in range(n_x)]
                out.append({"a": a, "b": b, "sim": sim, "metric": metric,
                            "calls": [CALLS[c] for c in calls]})
    return out


def figure_data(figure: Figure, res: Results, meta: dict[str, Any]) -> dict[str, Any]:
    """The figure's JSON object from a sweep folder's results (``meta``: profile, commit, and
    for a re-evaluation its record)."""
    if figure.curves:
        xs, series = _curve_series(figure, res)
    else:
        xs = sorted({res.x_of(c, figure.x_field) for c in res.cells})
        series = _grid_series(figure, res, xs)
    data = {"figure": figure.name, "profile": meta.get("profile"),
            "seeds": sorted({r["seed"] for r in res.rows}), "commit": meta.get("commit"),
            "x": {"field": figure.x_field, "values": xs}, "series": series,
            "dao_engaged_fraction": cell_fractions(res.folder, res.cells, res.rows),
            "verdicts": _verdicts(figure, series, len(xs))}
    for key in ("geometry", "reevaluation"):
        if meta.get(key) is not None:
            data[key] = meta[key]
    if meta.get("reevaluation") is not None:  # the curves are the trainings': the final policies
        finals = series
        if figure.curves:  # what the re-evaluation evaluated, with its episodes and intervals
            finals = data["final"] = _final_series(figure, res)
        data["gap_3d_2d"] = gaps(finals, len(xs))
        data["transfer_targets"] = transfer_targets(finals, _speeds(figure, res, xs))
    return data


def _speeds(figure: Figure, res: Results, xs: list[Any]) -> list[float]:
    """The relative speed of each point (a curve figure: of its one point, the finals)."""
    if figure.curves:
        speeds = {float(c["task"]["relative_speed"]) for c in res.cells.values()}
        if len(speeds) != 1:
            raise ValueError(f"{figure.name}: a curve figure's cells fly at one relative speed, "
                             f"not {sorted(speeds)}")
        return [speeds.pop()]
    return [float(next(c["task"]["relative_speed"] for cid, c in res.cells.items()
                       if res.x_of(cid, figure.x_field) == x)) for x in xs]


def _final_series(figure: Figure, res: Results) -> list[dict[str, Any]]:
    """A curve figure's final policies as one-point series (what a re-evaluation evaluates)."""
    drawn = {name: CURVE_SERIES[name] for name in res.series if name in CURVE_SERIES}
    return [_entry(drawn[name], sim, figure, [[r["eval"].get(sim) for r in res.rows_of(name)]])
            for name in drawn for sim in res.settings.get("evaluate", ["2d"])]


def gaps(series: list[dict[str, Any]], n_x: int) -> list[dict[str, Any]]:
    """Per series with both sims and metric of :data:`VERDICT_METRICS`: the mean in MuJoCo minus
    the mean in 2D at each x (None where either is missing; a curve figure: one value, its
    final policies', ``n_x`` aside)."""
    by = {(s["name"], s["sim"]): s for s in series}
    out = []
    for name in dict.fromkeys(s["name"] for s in series):
        if (name, "2d") not in by or (name, "3d") not in by:
            continue
        for metric in VERDICT_METRICS:
            two, three = by[name, "2d"][metric]["mean"], by[name, "3d"][metric]["mean"]
            out.append({"name": name, "metric": metric, "gap": [
                None if a is None or b is None else round(b - a, 6)
                for a, b in zip(two, three, strict=True)]})
    return out


# ---- the table ----
def _num(v: float, digits: int) -> str:
    return f"{v:.{digits}f}"


def _cell_text(stats: dict[str, Any], k: int) -> str:
    """One table cell: ``mean ± std [seeds' 95 % interval] W[Wilson 95 %]`` of x index k."""
    mean, std = stats["mean"][k], stats["std"][k]
    if mean is None:
        return "-"
    if isinstance(mean, list):
        return " / ".join("-" if m is None else _num(m, 1 if abs(m) >= 10 else 2) for m in mean)
    digits = 1 if abs(mean) >= 10 else 3
    text = _num(mean, digits) + ("" if std is None else f" ± {_num(std, digits)}")
    ci = stats["ci95"][k]
    if ci is not None and std:
        text += f" [{_num(ci[0], digits)}, {_num(ci[1], digits)}]"
    wil = stats.get("wilson95", [None] * (k + 1))[k]
    if wil is not None:
        text += f" W[{_num(wil[0], 3)}, {_num(wil[1], 3)}]"
    return text


def _metric_table(data: dict[str, Any], metric: str) -> list[str]:
    xs = data["x"]["values"]
    lines = [f"## {metric}", "", "| series | sim | " + " | ".join(map(str, xs)) + " |",
             "|---|---|" + "---|" * len(xs)]
    for s in data["series"]:
        cells = [_cell_text(s[metric], k) for k in range(len(xs))]
        lines.append(f"| {s['name']} | {s['sim']} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def _episodes_table(data: dict[str, Any]) -> list[str]:
    xs = data["x"]["values"]
    lines = ["## n_episodes", "", "Evaluation episodes per seed (and in all) of each point.", "",
             "| series | sim | " + " | ".join(map(str, xs)) + " |", "|---|---|" + "---|" * len(xs)]
    for s in data["series"]:
        n = s["n_episodes"]
        cells = [f"{'/'.join(map(str, eps)) or '-'} ({tot})"
                 for eps, tot in zip(n["per_seed"], n["total"], strict=True)]
        lines.append(f"| {s['name']} | {s['sim']} | " + " | ".join(cells) + " |")
    return [*lines, ""]


def figure_markdown(figure: Figure, data: dict[str, Any], sensors: str) -> str:
    """``figN.md``: one table per metric, a row per (series, sim), a column per x; the episodes
    counted; the DAO cells' engaged fraction, the verdicts and (re-evaluated) the 3D - 2D gap
    where the data has them."""
    seeds = ", ".join(map(str, data["seeds"])) or "none"
    lines = [f"# {figure.title}", "",
             f"Profile `{data['profile']}`, seeds {seeds}, commit `{data['commit']}`. Each cell: "
             "mean ± sample std over the seeds (ddof 1), [the 95 % t interval of the seeds' "
             "mean], and for the rates W[the 95 % Wilson interval over the seeds' episodes "
             f"pooled]; x: {figure.x_label} (`{data['x']['field']}`). `2d`: the 2D model; `3d`: "
             f"MuJoCo ({sensors} sensors). The scripted baselines (pursuit, pn) are evaluated "
             "once per point (std 0). Written by `mamtp experiment "
             f"{figure.name}` (docs/experiments.md).", ""]
    if data.get("reevaluation"):
        lines += [_reevaluation_line(data["reevaluation"]), ""]
    for metric in _metrics(figure):
        lines += _metric_table(data, metric)
    lines += _episodes_table(data)
    for extra in TABLES:
        lines += extra(data)
    return "\n".join(lines)


def _reevaluation_line(meta: dict[str, Any]) -> str:
    shown = ", ".join(f"{k} {v}" for k, v in meta.get("settings", {}).items())
    return (f"Re-evaluated (`mamtp experiment {meta.get('figure', '')} --reevaluate`, commit "
            f"`{meta.get('commit')}`): {shown}; rows in `{meta.get('rows')}`.")


def _section(title: str, intro: str, columns: Sequence[Any], rows: Iterable[Sequence[Any]]
             ) -> list[str]:
    """An optional section of ``figN.md``: its heading, one paragraph and a table."""
    return [f"## {title}", "", intro, "", "| " + " | ".join(map(str, columns)) + " |",
            "|" + "---|" * len(columns), *("| " + " | ".join(map(str, r)) + " |" for r in rows),
            ""]


def _dao_table(data: dict[str, Any]) -> list[str]:
    dao = data.get("dao_engaged_fraction") or {}
    if not dao:
        return []
    rows = [(cell, ", ".join("-" if f is None else f"{f:.3f}" for f in e["per_seed"].values()),
             "-" if e["mean"] is None else f"{e['mean']:.3f}") for cell, e in dao.items()]
    return _section("dao_engaged_fraction", "The share of each DAO cell's training updates made "
                    "while DAO's leader acted (Algorithm 1 starts it once the replay is full), "
                    "per seed and the mean.", ["cell", "seeds", "mean"], rows)


def _verdict_table(data: dict[str, Any]) -> list[str]:
    verdicts = data.get("verdicts") or []
    if not verdicts:
        return []
    rows = [(f"{v['a']} vs {v['b']}", v["sim"], v["metric"], *v["calls"]) for v in verdicts]
    return _section("verdicts", "A difference is called where the two series' intervals are "
                    "apart on every measure (docs/experiments.md, Verdicts): `>` / `<` the first "
                    "is higher / lower, `~` not called, `?` not enough data.",
                    ["pair", "sim", "metric", *data["x"]["values"]], rows)


def _gap_table(data: dict[str, Any]) -> list[str]:
    gaps = data.get("gap_3d_2d") or []
    if not gaps:
        return []
    xs = data["x"]["values"] if len(gaps[0]["gap"]) == len(data["x"]["values"]) else ["final"]
    rows = [(g["name"], g["metric"], *("-" if v is None else f"{v:+.3f}" for v in g["gap"]))
            for g in gaps]
    return _section("gap_3d_2d", "MuJoCo minus the 2D model, per series and point: the "
                    "difference of the means over the seeds (3d - 2d; a curve figure: of the "
                    "final policies).", ["series", "metric", *xs], rows)


def _final_table(data: dict[str, Any]) -> list[str]:
    """A re-evaluated curve figure's final policies: every metric, with the episodes."""
    finals = data.get("final") or []
    if not finals:
        return []
    rows = []
    for s in finals:
        n = s["n_episodes"]
        eps = f"{'/'.join(map(str, n['per_seed'][0])) or '-'} ({n['total'][0]})"
        rows.append((s["name"], s["sim"], *(_cell_text(s[m], 0) for m in METRICS), eps))
    return _section("final", "The final policies as re-evaluated: mean ± sample std over the "
                    "seeds [the seeds' 95 % t interval] W[the pooled episodes' 95 % Wilson "
                    "interval]; episodes per seed (in all).",
                    ["series", "sim", *METRICS, "episodes"], rows)


def _targets_table(data: dict[str, Any]) -> list[str]:
    targets = data.get("transfer_targets") or []
    if not targets:
        return []
    n = len(targets[0]["collision"])
    xs = data["x"]["values"] if n == len(data["x"]["values"]) else ["final"]
    rows = [(t["name"], check, *("-" if v is None else v for v in t[check]))
            for t in targets for check in ("collision", "success", "steps")]
    return _section("transfer_targets", "The sim-to-sim targets on the means over the seeds "
                    "(docs/experiments.md, Transfer targets): MuJoCo collisions at most 2D's + "
                    f"{COLLISION_MARGIN}; at relative speeds {' and '.join(map(str, CLOSE_SPEEDS))}"
                    f", where 2D success is at least {TRANSFERRED_SUCCESS}, MuJoCo success "
                    f"within {SUCCESS_TOLERANCE} of 2D and steps within "
                    f"{STEPS_TOLERANCE:.0%}; `-`: not applicable.",
                    ["series", "target", *xs], rows)


TABLES = (_dao_table, _verdict_table, _final_table, _gap_table, _targets_table)  # of figN.md


# ---- the plot ----
def _nan(values: Sequence[Any]) -> list[float]:
    return [math.nan if v is None else float(v) for v in values]


def _bounds(intervals: Sequence[Any], y: Sequence[float]) -> tuple[list[float], list[float]]:
    """Lower and upper ends of the intervals (the mean where there is none)."""
    lo = [m if iv is None else float(iv[0]) for iv, m in zip(intervals, y, strict=True)]
    hi = [m if iv is None else float(iv[1]) for iv, m in zip(intervals, y, strict=True)]
    return lo, hi


def _plot(ax: Any, figure: Figure, xs: list[Any], entry: dict[str, Any], metric: str) -> None:
    """One series on one panel: the mean with the seeds' 95 % interval (bars; bands for the
    curves) and, for the rates of the points, the Wilson interval behind (a wide pale bar)."""
    color = COLORS.get(entry["name"], "tab:gray")
    style = "-" if entry["sim"] == "2d" else "--"
    stats = entry[metric]
    if metric == RETURN:  # one line per pursuer
        width = max((len(m) for m in stats["mean"] if m), default=0)
        for i, marker in zip(range(width), "osv^<>Dph*", strict=False):
            column = [None if not m else m[i] for m in stats["mean"]]
            ax.plot(xs, _nan(column), style, color=color, marker=marker, markersize=3, lw=1)
        return
    y = _nan(stats["mean"])
    if figure.curves:
        lo, hi = _bounds(stats["ci95"], y)
        ax.plot(xs, y, style, color=color, lw=1.3)
        ax.fill_between(xs, lo, hi, color=color, alpha=0.12, lw=0)
        return
    if stats.get("wilson95"):
        wlo, whi = _bounds(stats["wilson95"], y)
        ax.vlines(xs, wlo, whi, color=color, alpha=0.25, lw=5)
    ax.errorbar(xs, y, yerr=error_bars(y, stats["ci95"]), fmt=style, color=color, marker="o",
                markersize=4, capsize=3, lw=1.3)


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
                 seeds: Sequence[int] | None = None,
                 rows_of: Callable[[list[dict[str, Any]]], list[dict[str, Any]]] | None = None
                 ) -> list[Path]:
    """``figN.json``, ``figN.md`` and ``figN.png`` in ``out`` from the sweep folder ``folder``
    (``rows_of``: :class:`Results`')."""
    out = Path(out)
    res = Results(folder, seeds, rows_of)
    data = figure_data(figure, res, meta)
    sensors = (meta.get("reevaluation") or {}).get("settings", {}).get("sensors")
    res.settings = {**res.settings, **({"sensors": sensors} if sensors else {})}
    paths = [out / f"{figure.name}.{ext}" for ext in ("json", "md", "png")]
    write_text_atomic(paths[0], json.dumps(data, indent=1) + "\n")
    write_text_atomic(paths[1], figure_markdown(figure, data, res.settings.get("sensors", "rtk")))
    draw_figure(figure, data, paths[2])
    return paths
