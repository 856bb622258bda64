"""The sim-to-sim targets of a re-evaluated figure (mamtp/experiments/targets.py) on hand-made
series: every threshold at and just beyond its boundary."""

from __future__ import annotations

from mamtp.experiments.targets import MET, MISSED, transfer_targets


def _entry(name: str, sim: str, success: list, steps: list, collision: list) -> dict:
    return {"name": name, "sim": sim, "success_rate": {"mean": success},
            "mean_steps_success": {"mean": steps}, "collision_rate": {"mean": collision}}


SPEEDS = [0.8, 0.9, 1.0, 0.8]


def test_each_target_at_its_boundary_and_beyond():
    """Point 0: everything exactly at its tolerance (met); point 1 just beyond each (missed);
    point 2 at 1.0, 2D success 0.95 and MuJoCo far off, where only the collision target
    applies; point 3: 2D success 0.85, below 0.9, so success and steps do not apply."""
    series = [
        _entry("a", "2d", [0.95, 0.95, 0.95, 0.85], [100.0, 100.0, 100.0, 90.0],
               [0.0, 0.10, 0.0, 0.0]),
        _entry("a", "3d", [0.90, 0.899, 0.1, 0.5], [110.0, 89.9, 400.0, 200.0],
               [0.02, 0.1201, 0.5, 0.0]),
        _entry("only2d", "2d", [1.0] * 4, [50.0] * 4, [0.0] * 4),
    ]
    [t] = transfer_targets(series, SPEEDS)
    assert t["name"] == "a"
    assert t["collision"] == [MET, MISSED, MISSED, MET]
    assert t["success"] == [MET, MISSED, None, None]
    assert t["steps"] == [MET, MISSED, None, None]


def test_mujoco_better_than_2d_is_still_within_the_tolerance_and_missing_data_is_none():
    series = [_entry("b", "2d", [0.9, None], [100.0, 50.0], [0.05, None]),
              _entry("b", "3d", [0.96, 1.0], [None, 50.0], [0.0, 0.0])]
    [t] = transfer_targets(series, [0.9, 0.8])
    assert t["success"] == [MISSED, None]  # +0.06 is not within 0.05 either way
    assert t["steps"] == [None, None] and t["collision"] == [MET, None]
