"""The remedy study's gap table and verdicts (mamtp/studies/remedy.py), on hand-made rows."""

from __future__ import annotations

import json

import pytest

from mamtp.studies import remedy


def _row(series: str, seed: int, s2: float, s3: float, t3: float = 0.0, status: str = "done",
         episodes: int = 100):
    report = {"episodes": episodes, "collision_rate": 0.0}
    return {"cell": series, "seed": seed, "series": series, "status": status,
            "eval": {"2d": {**report, "success_rate": s2, "timeout_rate": 1 - s2},
                     "3d": {**report, "success_rate": s3, "timeout_rate": t3}}}


ROWS = [
    # baseline: gaps -0.20, -0.18, -0.16 (mean -0.18)
    *[_row("matd3", k, s2, s3, 0.1) for k, (s2, s3) in enumerate([(0.9, 0.7), (0.88, 0.7),
                                                                  (0.86, 0.7)])],
    # gaps 0.00, -0.02, -0.01 (mean -0.01: halved and more, apart from the baseline's), 2D kept
    *[_row("good", k, s2, s3) for k, (s2, s3) in enumerate([(0.9, 0.9), (0.88, 0.86),
                                                            (0.87, 0.86)])],
    # gaps halved but 2D success 0.1 lower
    *[_row("worse2d", k, s2, s3) for k, (s2, s3) in enumerate([(0.8, 0.8), (0.7, 0.7),
                                                               (0.75, 0.75)])],
    # gaps -0.08 on 20 episodes a seed: apart over the seeds, not over the episodes (3D 48 of
    # 60, W[0.68, 0.88], against the baseline's 210 of 300, W[0.65, 0.75])
    *[_row("close", k, 0.88, 0.8, episodes=20) for k in range(3)],
    # gaps -0.30, 0.10, -0.02 (mean -0.073: halved on the mean, not beyond the seeds' spread)
    *[_row("noisy", k, s2, s3) for k, (s2, s3) in enumerate([(0.9, 0.6), (0.88, 0.98),
                                                             (0.86, 0.84)])],
    _row("unfinished", 0, 0.5, 0.5, status="failed"),
]


def test_the_gaps_per_seed_and_their_statistics():
    table = remedy.series_table(ROWS)
    assert list(table) == ["matd3", "good", "worse2d", "close", "noisy"]  # unfinished left out
    base = table["matd3"]
    assert base["gap"]["per_seed"] == [-0.2, -0.18, -0.16]
    assert base["gap"]["mean"] == pytest.approx(-0.18)
    assert base["gap"]["std"] == pytest.approx(0.02)  # sample std of -0.20, -0.18, -0.16
    assert base["3d"]["success_rate"]["wilson95"] is not None
    assert base["2d"]["episodes_per_seed"] == [100, 100, 100]


def test_the_verdicts_follow_the_rule():
    table = remedy.series_table(ROWS)
    base = table["matd3"]
    assert remedy.verdict(table["good"], base) == "meets"
    assert remedy.verdict(table["worse2d"], base) == "misses"  # 2D success not kept
    assert remedy.verdict(table["close"], base) == "unresolved"  # the episodes cannot tell
    assert remedy.verdict(table["noisy"], base) == "unresolved"  # the seeds cannot tell
    assert remedy.verdict(base, base) == "misses"  # -0.18 is not half of -0.18


def test_the_command_writes_both_files_and_refuses_a_missing_baseline(tmp_path, capsys):
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in ROWS))
    assert remedy.main([str(tmp_path)]) == 0
    result = json.loads((tmp_path / "remedy.json").read_text())
    assert result["verdicts"] == {"good": "meets", "worse2d": "misses", "close": "unresolved",
                                  "noisy": "unresolved"}
    assert "| good |" in (tmp_path / "remedy.md").read_text()
    with pytest.raises(SystemExit, match="--baseline 'nope'"):
        remedy.main([str(tmp_path), "--baseline", "nope"])
