"""95 % intervals of an evaluation's figures: Wilson score intervals for rates over episodes,
t intervals for means (over episodes or over training seeds).

The experiment figures (:mod:`mamtp.experiments.stats`) and ``sim2sim.json`` use these."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy import stats as sps

LEVEL = 0.95
RATES = ("success_rate", "collision_rate", "timeout_rate")


def sample_std(values: Sequence[float]) -> float | None:
    """The sample std (ddof = 1) of ``values`` (None for fewer than two)."""
    k = len(values)
    if k < 2:
        return None
    mean = sum(values) / k
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (k - 1))


def t_interval(values: Sequence[float]) -> tuple[float, float] | None:
    """The 95 % t interval of the mean of ``values`` (None for fewer than two)."""
    k = len(values)
    if k < 2:
        return None
    mean = sum(values) / k
    sd = sample_std(values)
    half = float(sps.t.ppf(0.5 + LEVEL / 2, k - 1)) * sd / math.sqrt(k)
    return mean - half, mean + half


def wilson(successes: float, n: int) -> tuple[float, float] | None:
    """The 95 % Wilson score interval of a rate of ``successes`` (rounded to a count) in ``n``
    trials (None for n = 0): ``(p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)``,
    computed by SciPy's ``binomtest(...).proportion_ci(method="wilson")``."""
    if n <= 0:
        return None
    ci = sps.binomtest(round(successes), n).proportion_ci(confidence_level=LEVEL, method="wilson")
    return float(ci.low), float(ci.high)


def episode_intervals(records: Sequence[dict[str, Any]]) -> dict[str, list[float] | None]:
    """Per figure of an evaluation's episode ``records``, its 95 % interval over the episodes:
    Wilson for :data:`RATES`, the t interval of the mean steps of the successes (None where
    fewer than two succeeded)."""
    n = len(records)
    out: dict[str, list[float] | None] = {}
    for rate in RATES:
        outcome = rate.removesuffix("_rate")
        ci = wilson(sum(r["outcome"] == outcome for r in records), n)
        out[rate] = None if ci is None else list(ci)
    steps = t_interval([float(r["steps"]) for r in records if r["outcome"] == "success"])
    out["mean_steps_success"] = None if steps is None else list(steps)
    return out


def error_bars(values: Sequence[float | None], intervals: Sequence[Sequence[float] | None]
               ) -> np.ndarray:
    """Matplotlib's ``yerr``: the [2, k] distances below and above each value to its interval
    (0 where there is none, or the value is None or NaN). A value outside its own interval by
    more than rounding (1e-6 relative) is refused in one line."""
    out = np.zeros((2, len(values)))
    for k, (v, ci) in enumerate(zip(values, intervals, strict=True)):
        if ci is None or v is None or not math.isfinite(v):
            continue
        lo, hi = float(ci[0]), float(ci[1])
        tol = 1e-6 * max(1.0, abs(v))
        if not lo - tol <= v <= hi + tol:
            raise ValueError(f"value {v} lies outside its interval [{lo}, {hi}]")
        out[:, k] = max(v - lo, 0.0), max(hi - v, 0.0)
    return out
