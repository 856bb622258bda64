"""The statistics of a figure's points, the verdict rule and DAO's engaged fraction, against
exact oracles: intervals derived by hand, and tiny real trainings whose updates and leader are
counted as they happen."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp.experiments.dao import Schedule, engaged_fraction
from mamtp.experiments.stats import point_stats, sample_std, t_interval, wilson
from mamtp.experiments.verdicts import compare, differs


# ---- intervals ----
def test_the_sample_std_and_the_t_interval_of_three_seeds_by_hand():
    """Values 0.2, 0.4, 0.6: mean 0.4, sample std 0.2, t(0.975, 2) = 4.302652729749464, half
    width 4.302652729749464 * 0.2 / sqrt(3)."""
    assert sample_std([0.2, 0.4, 0.6]) == pytest.approx(0.2, abs=1e-15)
    half = 4.302652729749464 * 0.2 / math.sqrt(3)
    lo, hi = t_interval([0.2, 0.4, 0.6])
    assert (lo, hi) == pytest.approx((0.4 - half, 0.4 + half), abs=1e-12)
    assert t_interval([0.5]) is None and sample_std([0.5]) is None


def test_the_wilson_interval_by_hand():
    """10 of 20, z = 1.959963984540054: centre 0.5, half width z sqrt(1/80 + z^2/1600) / (1 +
    z^2/20); 0 of 10: lower end 0, upper z^2/10 / (1 + z^2/10)."""
    z = 1.959963984540054
    half = z * math.sqrt(0.25 / 20 + z * z / 1600) / (1 + z * z / 20)
    assert wilson(10, 20) == pytest.approx((0.5 - half, 0.5 + half), abs=1e-12)
    lo, hi = wilson(0, 10)
    assert lo == 0.0 and hi == pytest.approx((z * z / 10) / (1 + z * z / 10), abs=1e-12)
    assert wilson(0, 0) is None


def test_a_point_pools_the_seeds_episodes_for_its_wilson_interval():
    stats = point_stats([0.5, 0.25], [4, 8], rate=True)
    assert stats["mean"] == 0.375 and stats["n_seeds"] == 2
    assert stats["wilson95"] == [round(v, 6) for v in wilson(4, 12)]  # 2 + 2 of 4 + 8
    assert stats["std"] == round(sample_std([0.5, 0.25]), 6)
    once = point_stats([0.3], [10], rate=True, once=True)
    assert once["std"] == 0.0 and once["ci95"] == [0.3, 0.3]
    steps = point_stats([50.0, None, 70.0], [10, 10, 10], rate=False)
    assert "wilson95" not in steps and steps["mean"] == 60.0 and steps["n_seeds"] == 2


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 50), st.integers(1, 50))
def test_the_wilson_interval_holds_the_rate_inside_zero_one(k, extra):
    n = k + extra
    lo, hi = wilson(k, n)
    assert 0.0 <= lo <= k / n <= hi <= 1.0


# ---- the verdict rule ----
def _point(ci, wil=None, mean=None):
    mean = (ci[0] + ci[1]) / 2 if mean is None else mean
    out = {"mean": mean, "ci95": list(ci)}
    if wil is not None:
        out["wilson95"] = list(wil)
    return out


@pytest.mark.parametrize(("a", "b", "expected"), [
    (_point((0.8, 0.9), (0.82, 0.88)), _point((0.5, 0.6), (0.52, 0.58)), 1),  # apart on both
    (_point((0.5, 0.6), (0.52, 0.58)), _point((0.8, 0.9), (0.82, 0.88)), -1),
    (_point((0.6, 0.9), (0.72, 0.78)), _point((0.5, 0.7), (0.52, 0.58)), 0),  # seeds overlap
    (_point((0.8, 0.9), (0.6, 0.95)), _point((0.5, 0.6), (0.52, 0.7)), 0),  # Wilson overlaps
    (_point((0.7, 0.8), (0.7, 0.8)), _point((0.6, 0.7), (0.6, 0.7)), 0),  # touching: overlap
    (_point((0.8, 0.9)), _point((0.5, 0.6)), 1),  # not a rate: the seeds' intervals alone
    ({"mean": 0.8, "ci95": None, "wilson95": [0.7, 0.9]}, _point((0.5, 0.6), (0.5, 0.6)), None),
    (_point((0.8, 0.9), (0.82, 0.88)), {"mean": 0.5, "ci95": [0.4, 0.6], "wilson95": None}, None),
])
def test_a_difference_is_called_only_where_both_intervals_are_apart(a, b, expected):
    assert compare(a, b) == expected
    assert differs(a, b) == (None if expected is None else expected != 0)
    assert compare(b, a) == (None if expected is None else -expected)


# ---- DAO's engaged fraction ----
TINY = {"hidden": [8], "eval_episodes": 1, "checkpoint_every": 1000, "expl_decay_episodes": 10}


def _counted_training(tmp_path, monkeypatch, train: dict) -> tuple[float, int]:
    """Train a tiny 2v2 run, counting the updates each step makes and whether a leader acted
    when they were made: (engaged share, updates)."""
    import mamtp.training.run as run_mod

    counts = {"under": 0, "all": 0}
    learn = run_mod.learn

    def counting(run):
        before = run.state.agent.updates
        learn(run)
        made = run.state.agent.updates - before
        counts["all"] += made
        counts["under"] += made if run.state.leader is not None else 0

    monkeypatch.setattr(run_mod, "learn", counting)
    config = {"task": {"n_pursuers": 2, "n_evaders": 2, "max_steps": 15},
              "train": {**TINY, "algo": "dao-matd3", **train}}
    out = tmp_path / "run"
    run_mod.train(config, out_dir=out, seed=0, progress=False)
    assert counts["all"] > 0
    return counts["under"] / counts["all"], counts["all"]


@pytest.mark.parametrize("train", [
    # the buffer fills mid-run with epsilon episodes ended; fractional credit per step
    {"episodes": 24, "num_envs": 2, "replay_size": 120, "batch_size": 16, "warmup_steps": 24,
     "updates_per_step": 0.3, "dao_epsilon": 2, "eval_every": 2},
    # the buffer is full before epsilon episodes have ended: the episodes decide
    {"episodes": 30, "num_envs": 3, "replay_size": 20, "batch_size": 8, "warmup_steps": 8,
     "updates_per_step": 0.5, "dao_epsilon": 12, "eval_every": 4},
    # the buffer never fills: DAO-MATD3 was MATD3 throughout
    {"episodes": 6, "num_envs": 2, "replay_size": 5000, "batch_size": 8, "warmup_steps": 8,
     "updates_per_step": 0.25, "dao_epsilon": 2, "eval_every": 2},
    # the leader picked on evaluation, after the step's updates (beyond the paper)
    {"episodes": 16, "num_envs": 2, "replay_size": 60, "batch_size": 8, "warmup_steps": 8,
     "updates_per_step": 0.4, "dao_epsilon": 4, "eval_every": 2, "dao_leader_pick": "evaluated"},
])
def test_the_engaged_fraction_is_what_a_real_training_counts(tmp_path, monkeypatch, train):
    counted, updates = _counted_training(tmp_path, monkeypatch, train)
    assert engaged_fraction(tmp_path / "run") == pytest.approx(counted, abs=1e-12)
    if train["replay_size"] == 5000:
        assert counted == 0.0
    else:
        assert 0.0 < counted < 1.0


def test_the_schedule_replays_the_updates_of_committed_quick_runs():
    """fig12 policy3-dao at 1.2, seed 0 (400 episodes of 500 steps, 64 envs): 3500 steps, updates
    from step 157 (10,048 >= the 10,000-step warm-up), 8 a step: (3500 - 156) * 8 = 26,752;
    the buffer (10^5) full at step 1563, 128 episodes ended by step 1000 (64,000 steps), so
    the leader acts from step 1563: (3500 - 1562) * 8 / 26,752."""
    from pathlib import Path

    run = (Path(__file__).resolve().parents[2] / "results" / "experiments" / "sweeps" / "fig12"
           / "runs" / "policy3-dao,relative_speed=1.2" / "seed0")
    if not (run / "metrics.csv").is_file():
        pytest.skip("the committed quick results are not in this checkout")
    assert engaged_fraction(run) == pytest.approx((3500 - 1562) * 8 / 26752, abs=1e-15)
    s = Schedule(64, 100_000, 256, 10_000, 0.125, 100, 100, False)
    assert s.full_step == 1563 and s.updates_through(3500) == 26752
    # fig12 mamtp at 1.1, seed 0: evaluations every 250 episodes, the first (250) at 110,464
    # steps, after the buffer filled; at step 1563 each of the 64 environments had ended at
    # least 1563 // 500 = 3 episodes (192 >= 100): the leader acts from step 1563 again
    # (175,808 steps = step 2747, 20,728 updates)
    mamtp = run.parents[1] / "mamtp,relative_speed=1.1" / "seed0"
    assert engaged_fraction(mamtp) == pytest.approx((20728 - 1406 * 8) / 20728, abs=1e-15)


def test_a_matd3_run_has_no_engaged_fraction(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.toml").write_text('[train]\nalgo = "matd3"\n')
    (run / "metrics.csv").write_text("episode,env_steps,updates\n4,100,10\n")
    assert engaged_fraction(run) is None
