"""The verdict rule of the figures (docs/experiments.md, "Verdicts").

A difference between two series at one point, on one metric, is called only where both of the
point's intervals say so (:mod:`mamtp.experiments.stats`): the seeds' 95 % t intervals of the
two do not overlap, and, for a rate (success, collision, timeout), their 95 % Wilson intervals
over the pooled episodes do not overlap either, on the same side. Intervals that touch overlap.
A point without an interval needed (one seed; no episode counts) is not called either way.
"""

from __future__ import annotations

from typing import Any

from mamtp.experiments.stats import RATES


def _side(a: list[float] | None, b: list[float] | None) -> int | None:
    """+1 when interval a lies wholly above b, -1 below, 0 when they overlap; None if missing."""
    if a is None or b is None:
        return None
    if a[0] > b[1]:
        return 1
    if a[1] < b[0]:
        return -1
    return 0


def compare(a: dict[str, Any], b: dict[str, Any], rate: bool | None = None) -> int | None:
    """+1: series a is higher than b at this point, -1: lower, 0: no difference called; None:
    not enough data to call (a point's stats: ``ci95`` and, for a rate, ``wilson95``).
    ``rate`` None: a rate when the points carry a ``wilson95`` key."""
    rate = ("wilson95" in a or "wilson95" in b) if rate is None else rate
    sides = [_side(a.get("ci95"), b.get("ci95"))]
    if rate:
        sides.append(_side(a.get("wilson95"), b.get("wilson95")))
    if None in sides:
        return None
    return sides[0] if len(set(sides)) == 1 else 0


def differs(a: dict[str, Any], b: dict[str, Any], rate: bool | None = None) -> bool | None:
    """Whether a difference between a and b is called (:func:`compare`), None if it cannot be."""
    side = compare(a, b, rate)
    return None if side is None else side != 0


def at(entry: dict[str, Any], metric: str, k: int) -> dict[str, Any]:
    """The stats of a figure series entry's ``metric`` at x index ``k``."""
    stats = entry[metric]
    return {key: stats[key][k] for key in stats}


def is_rate(metric: str) -> bool:
    return metric in RATES
