"""An evaluation's 95 % intervals over its episodes (mamtp_mj/evaluation/intervals.py), on
hand-made records against the interval functions' own hand-derived oracles
(tests/app/test_experiment_stats.py)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.evaluation.intervals import episode_intervals, error_bars, t_interval, wilson


def _records(outcomes: list[str], steps: list[int]) -> list[dict]:
    return [{"episode": k, "outcome": o, "steps": s} for k, (o, s) in
            enumerate(zip(outcomes, steps, strict=True))]


def test_the_intervals_of_four_episodes_by_hand():
    """Two successes in 50 and 70 steps, a collision, a timeout: Wilson of 2, 1, 1 in 4; the
    steps' t interval 60 +- t(0.975, 1) * sqrt(200) / sqrt(2) = 60 +- 12.706204736174707 * 10."""
    out = episode_intervals(_records(["success", "collision", "success", "timeout"],
                                     [50, 20, 70, 500]))
    assert out["success_rate"] == list(wilson(2, 4))
    assert out["collision_rate"] == list(wilson(1, 4)) == out["timeout_rate"]
    lo, hi = out["mean_steps_success"]
    assert (lo, hi) == pytest.approx((60 - 127.06204736174707, 60 + 127.06204736174707),
                                     abs=1e-9)


def test_one_success_has_no_steps_interval_and_none_a_zero_based_rate():
    out = episode_intervals(_records(["success", "timeout", "timeout"], [40, 500, 500]))
    assert out["mean_steps_success"] is None
    assert out["collision_rate"][0] == 0.0 and out["collision_rate"] == list(wilson(0, 3))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.sampled_from(["success", "collision", "timeout", "crash"]), min_size=1,
                max_size=40), st.integers(0, 10_000))
def test_every_rate_lies_in_its_interval_and_the_mean_steps_in_theirs(outcomes, salt):
    steps = [1 + (salt * (k + 1)) % 499 for k in range(len(outcomes))]
    out = episode_intervals(_records(outcomes, steps))
    for rate in ("success", "collision", "timeout"):
        lo, hi = out[f"{rate}_rate"]
        assert 0.0 <= lo <= outcomes.count(rate) / len(outcomes) <= hi <= 1.0
    success_steps = [s for o, s in zip(outcomes, steps, strict=True) if o == "success"]
    if len(success_steps) >= 2:
        mean = sum(success_steps) / len(success_steps)
        assert out["mean_steps_success"] == list(t_interval(success_steps))
        lo, hi = out["mean_steps_success"]
        assert lo <= mean <= hi


def test_error_bars_are_the_distances_to_each_interval_and_refuse_a_value_outside():
    bars = error_bars([0.5, None, float("nan"), 10.0, 0.25],
                      [[0.25, 0.75], [0.1, 0.2], [0.0, 1.0], None, [0.25, 0.75]])
    assert bars.tolist() == [[0.25, 0.0, 0.0, 0.0, 0.0], [0.25, 0.0, 0.0, 0.0, 0.5]]
    assert error_bars([0.3], [[0.3000001, 0.5]])[0, 0] == 0.0  # rounding: at its lower end
    with pytest.raises(ValueError, match=r"value 0.9 lies outside its interval \[0.1, 0.5\]"):
        error_bars([0.9], [[0.1, 0.5]])


def test_the_sim2sim_table_prints_the_intervals_only_where_the_result_has_them():
    from mamtp_mj.evaluation.sim2sim import COMPARED, table

    two = {"success_rate": 1.0, "mean_steps_success": 50.0}
    three = {"success_rate": 0.9, "mean_steps_success": 55.0}
    result = {"2d": two, "3d": three, "diff": {"success_rate": -0.1, "mean_steps_success": 5.0}}
    plain = table(result).splitlines()
    assert len(plain) == 1 + len(COMPARED) and "95 %" not in plain[0]
    ci = {"success_rate": [0.963, 1.0], "mean_steps_success": [49.0, 51.0]}
    with_ci = table({**result, "ci95": {"2d": ci, "3d": {"success_rate": [0.82, 0.95]}}})
    lines = {line.split()[0]: line for line in with_ci.splitlines()[1:]}
    assert "2D 95 %" in with_ci.splitlines()[0]
    assert lines["success_rate"].endswith("[0.963, 1.000]      [0.820, 0.950]")
    assert lines["mean_steps_success"].endswith("[49.0, 51.0]                   -")
