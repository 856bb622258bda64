"""The seed-set comparison (``python -m mamtp.studies.seed_sets``): an exact permutation test of
the difference of two groups' mean final metrics, on learner-study and PPO summaries."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp.studies import seed_sets


def brute_force_p(a: list[float], b: list[float]) -> float:
    """Two-sided p by enumerating every split of the pooled values (the oracle)."""
    pooled, k = a + b, len(a)
    observed = abs(np.mean(b) - np.mean(a))
    hits = total = 0
    for idx in itertools.combinations(range(len(pooled)), k):
        x = [pooled[i] for i in idx]
        y = [pooled[i] for i in range(len(pooled)) if i not in idx]
        hits += abs(np.mean(y) - np.mean(x)) >= observed - 1e-12
        total += 1
    return hits / total


def test_hand_derived_p_values() -> None:
    # {1,2} against {3,4}: of the 6 splits, B - A is 2, 1, 0, 0, -1, -2; |d| >= 2 in 2 of them
    r = seed_sets.compare([1, 2], [3, 4])
    assert (r["mean_a"], r["mean_b"], r["b_minus_a"]) == (1.5, 3.5, 2.0)
    assert math.isclose(r["p_value"], 1 / 3) and r["exact"]
    # three against three, fully apart: only the observed split and its mirror, 2 of 20
    assert math.isclose(seed_sets.compare([1, 2, 3], [4, 5, 6])["p_value"], 0.1)
    # identical groups: every split is at least as far apart as the observed (0)
    assert seed_sets.compare([2, 2], [2, 2])["p_value"] == 1.0
    # an uneven split {150,150} | {150,151,151}: |B - A| = 2/3 in the 3 splits with no 151 in A,
    # 1 in the one with both, 1/6 in the other 6: p = 4/10 (doubling one tail would give 0.6)
    assert math.isclose(seed_sets.compare([150, 150], [150, 151, 151])["p_value"], 0.4)


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(150, 250), min_size=2, max_size=4),
       st.lists(st.integers(150, 250), min_size=2, max_size=4))
def test_matches_enumeration_and_is_symmetric(a: list[int], b: list[int]) -> None:
    r = seed_sets.compare(a, b)
    swapped = seed_sets.compare(b, a)
    assert math.isclose(r["p_value"], brute_force_p([float(x) for x in a], [float(x) for x in b]),
                        rel_tol=1e-9)
    assert math.isclose(r["p_value"], swapped["p_value"]) and 0 < r["p_value"] <= 1
    assert math.isclose(r["b_minus_a"], -swapped["b_minus_a"], abs_tol=1e-12)


def test_large_groups_are_sampled_reproducibly() -> None:
    rng = np.random.default_rng(3)
    a, b = rng.normal(200, 10, 12).tolist(), rng.normal(190, 10, 12).tolist()  # C(24,12) splits
    r1, r2 = seed_sets.compare(a, b, seed=5), seed_sets.compare(a, b, seed=5)
    assert not r1["exact"] and r1 == r2


def _study(path: Path, finals: list[tuple[float, float | None]]) -> Path:
    per_seed = [{"seed": k, "final": {"success_rate": s, "mean_steps_success": n}}
                for k, (s, n) in enumerate(finals)]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"per_seed": per_seed}))
    return path


def test_reads_studies_and_ppo_runs_and_skips_runs_without_successes(tmp_path: Path) -> None:
    a = _study(tmp_path / "a" / "summary.json", [(1.0, 200.0), (0.0, None), (0.9, 210.0)])
    ppo = []
    for seed, steps in ((0, 180.0), (1, 184.0)):
        ppo.append(tmp_path / f"ppo{seed}" / "summary.json")
        ppo[-1].parent.mkdir()
        ppo[-1].write_text(json.dumps({"success_rate": 1.0, "mean_steps_success": steps}))
    r = seed_sets.compare_groups([a], ppo)
    assert r["success_rate"]["runs_a"] == 3 and r["mean_steps_success"]["runs_a"] == 2
    assert r["mean_steps_success"]["runs_b"] == 2
    assert math.isclose(r["mean_steps_success"]["b_minus_a"], -23.0)
    # a group left with one run (the other failed every episode) is refused in one line
    lone = _study(tmp_path / "lone.json", [(1.0, 200.0), (0.0, None)])
    with pytest.raises(SystemExit, match="at least 2"):
        seed_sets.compare_groups([lone], ppo)


def test_cli_table_json_and_one_line_errors(tmp_path: Path) -> None:
    a = _study(tmp_path / "a.json", [(1.0, 200.0), (0.98, 204.0)])
    b = _study(tmp_path / "b.json", [(1.0, 190.0), (1.0, 188.0)])
    out = tmp_path / "cmp" / "result.json"
    run = subprocess.run([sys.executable, "-m", "mamtp.studies.seed_sets", "--a", str(a),
                          "--b", str(b), "--out", str(out)], capture_output=True, text=True)
    assert run.returncode == 0, run.stderr
    assert "| mean_steps_success | 2 / 2 | 202.0 | 189.0 | -13.0 | 0.333 |" in run.stdout
    assert json.loads(out.read_text())["success_rate"]["p_value"] == 1.0
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"something": 1}))
    for files in ([str(tmp_path / "missing.json")], [str(bad)]):
        err = subprocess.run([sys.executable, "-m", "mamtp.studies.seed_sets", "--a", *files,
                              "--b", str(b)], capture_output=True, text=True)
        assert err.returncode != 0 and len(err.stderr.strip().splitlines()) == 1, err.stderr
