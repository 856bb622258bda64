"""The sim-to-sim targets of a re-evaluated figure (beyond the paper; docs/experiments.md,
"Transfer targets"): at every point, MuJoCo's collision rate at most the 2D rate plus
:data:`COLLISION_MARGIN`; at the relative speeds :data:`CLOSE_SPEEDS`, for a series whose 2D
success is at least :data:`TRANSFERRED_SUCCESS`, MuJoCo's success within
:data:`SUCCESS_TOLERANCE` of 2D and its mean steps of successes within :data:`STEPS_TOLERANCE`
(relative). Each is judged on the means over the seeds; the figure's intervals say how sure.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

COLLISION_MARGIN = 0.02  # MuJoCo collisions at most the 2D rate + this
SUCCESS_TOLERANCE = 0.05  # |MuJoCo success - 2D success| at most this ...
STEPS_TOLERANCE = 0.10  # ... and |MuJoCo steps / 2D steps - 1| at most this ...
CLOSE_SPEEDS = (0.8, 0.9)  # ... at these relative speeds ...
TRANSFERRED_SUCCESS = 0.9  # ... for a series whose 2D success is at least this
MET, MISSED = "met", "missed"  # a check's outcome; None: it does not apply, or data is missing


def _mean(entry: dict[str, Any], metric: str, k: int) -> float | None:
    return entry[metric]["mean"][k]


def collision_check(two: dict[str, Any], three: dict[str, Any], k: int) -> str | None:
    """Point ``k``: MuJoCo's mean collision rate at most 2D's + :data:`COLLISION_MARGIN`."""
    a, b = _mean(two, "collision_rate", k), _mean(three, "collision_rate", k)
    if a is None or b is None:
        return None
    return MET if b <= a + COLLISION_MARGIN + 1e-12 else MISSED


def kept_checks(two: dict[str, Any], three: dict[str, Any], k: int, speed: float
                ) -> tuple[str | None, str | None]:
    """Point ``k`` at relative speed ``speed``: (success kept, steps kept), each None where
    the target does not apply (another speed, 2D success below :data:`TRANSFERRED_SUCCESS`)."""
    s2, s3 = _mean(two, "success_rate", k), _mean(three, "success_rate", k)
    if (s2 is None or s3 is None or s2 < TRANSFERRED_SUCCESS
            or not any(abs(speed - v) < 1e-9 for v in CLOSE_SPEEDS)):
        return None, None
    success = MET if abs(s3 - s2) <= SUCCESS_TOLERANCE + 1e-12 else MISSED
    t2, t3 = _mean(two, "mean_steps_success", k), _mean(three, "mean_steps_success", k)
    steps = None if not t2 or t3 is None else (
        MET if abs(t3 / t2 - 1.0) <= STEPS_TOLERANCE + 1e-12 else MISSED)
    return success, steps


def transfer_targets(series: Sequence[dict[str, Any]], speeds: Sequence[float]
                     ) -> list[dict[str, Any]]:
    """Per series with both sims: ``{"name", "collision", "success", "steps"}``, each a list
    over the points (``speeds[k]`` the relative speed of point k) of ``"met"``, ``"missed"``
    or None (not applicable)."""
    by = {(s["name"], s["sim"]): s for s in series}
    out = []
    for name in dict.fromkeys(s["name"] for s in series):
        if (name, "2d") not in by or (name, "3d") not in by:
            continue
        two, three = by[name, "2d"], by[name, "3d"]
        kept = [kept_checks(two, three, k, v) for k, v in enumerate(speeds)]
        out.append({"name": name,
                    "collision": [collision_check(two, three, k) for k in range(len(speeds))],
                    "success": [s for s, _ in kept], "steps": [t for _, t in kept]})
    return out

