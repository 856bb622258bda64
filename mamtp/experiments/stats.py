"""The statistics of a figure's point: over the training seeds and over the pooled episodes.

A point is one (series, sim, x): one report per seed (a baseline: one report, evaluated once).
Per metric it gets the mean over the seeds, the sample std over the seeds (ddof = 1), a 95 %
t interval for the mean over the seeds (``mean +- t(0.975, k-1) * std / sqrt(k)``, k seeds:
the seeds' mean values are the sample; it needs k >= 2) and, for the rates (success,
collision, timeout), a 95 % Wilson score interval for the rate over the seeds' episodes pooled
(the successes of every seed over the episodes of every seed). A baseline is deterministic
given its episodes: evaluated once, its std is 0 and its seeds' interval the point itself; its
Wilson interval is over its own episodes. These are the inputs of the verdict rule
(:mod:`mamtp.experiments.verdicts`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from mamtp_mj.evaluation.intervals import RATES, sample_std, t_interval, wilson

__all__ = ["RATES", "list_stats", "point_stats", "sample_std", "t_interval", "wilson"]

DIGITS = 6


def _round(v: float | None) -> float | None:
    return None if v is None else round(v, DIGITS)


def _pair(interval: tuple[float, float] | None) -> list[float] | None:
    return None if interval is None else [_round(interval[0]), _round(interval[1])]


def point_stats(values: Sequence[float | None], episodes: Sequence[int | None], rate: bool,
                once: bool = False) -> dict[str, Any]:
    """The statistics of one metric at one point from each seed's value and its episode count
    (``once``: a baseline, evaluated once: std 0). Keys ``mean``, ``std``, ``ci95`` (the seeds'
    t interval), ``n_seeds`` and, for a rate, ``wilson95`` (the pooled episodes')."""
    pairs = [(float(v), e) for v, e in zip(values, episodes, strict=True)
             if v is not None and math.isfinite(float(v))]
    vals = [v for v, _ in pairs]
    out: dict[str, Any] = {"mean": None, "std": None, "ci95": None, "n_seeds": len(vals)}
    if rate:
        out["wilson95"] = None
    if not vals:
        return out
    mean = sum(vals) / len(vals)
    out["mean"] = _round(mean)
    if once:
        out["std"], out["ci95"] = 0.0, [_round(mean), _round(mean)]
    else:
        out["std"], out["ci95"] = _round(sample_std(vals)), _pair(t_interval(vals))
    if rate and all(e is not None for _, e in pairs):
        n = sum(int(e) for _, e in pairs)
        out["wilson95"] = _pair(wilson(sum(round(v * int(e)) for v, e in pairs), n))
    return out


def list_stats(values: Sequence[list[float] | None], once: bool = False) -> dict[str, Any]:
    """:func:`point_stats` elementwise for a list-valued metric (each pursuer's return); no
    Wilson interval."""
    vals = [v for v in values if v]
    if not vals:
        return {"mean": None, "std": None, "ci95": None, "n_seeds": 0}
    columns = [point_stats(list(col), [None] * len(col), rate=False, once=once)
               for col in zip(*vals, strict=False)]
    return {key: [c[key] for c in columns] for key in ("mean", "std", "ci95")} | {
        "n_seeds": len(vals)}
