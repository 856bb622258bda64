"""Intervals of the studies' rates: Wilson's over the episodes of one evaluation, the sample
standard deviation over seeds (runs)."""

from __future__ import annotations

import math
from collections.abc import Sequence

from scipy.stats import binomtest

CONFIDENCE = 0.95


def wilson(rate: float, episodes: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval (low, high) of a rate measured over ``episodes`` episodes."""
    if episodes < 1:
        raise ValueError(f"episodes={episodes}: a rate needs at least 1 episode")
    k = round(rate * episodes)
    ci = binomtest(k, episodes).proportion_ci(confidence_level=confidence, method="wilson")
    return float(ci.low), float(ci.high)


def seed_std(values: Sequence[float]) -> float | None:
    """Sample standard deviation (ddof 1) over seeds; None below two values."""
    if len(values) < 2:
        return None
    mean = sum(values) / len(values)
    return math.sqrt(sum((v - mean) ** 2 for v in values) / (len(values) - 1))
