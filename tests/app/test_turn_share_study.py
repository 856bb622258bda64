"""The turn-share study (``python -m mamtp.studies.turn_share``): the share it counts, what it
reads of the MuJoCo rows, its files, one-line refusals."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp.studies import turn_share as ts

FIG8 = Path(__file__).resolve().parents[2] / "results" / "experiments" / "sweeps" / "fig8"
CELL, TAG = "policy3,n_pursuers=7,n_evaders=7", "3d-100-rtk-cbf100"


@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=50))
@settings(max_examples=60, deadline=None)
def test_the_share_counts_the_commands_at_the_full_rate(actions):
    expected = sum(abs(a) >= ts.FULL_TURN for a in actions) / len(actions)
    assert ts.full_turn_share(np.array(actions)) == pytest.approx(expected)


def test_the_flight_figures_from_a_summary():
    row = {"episodes": 10, "mean_steps": 50.0, "mean_steps_success": 60.0, "collision_rate": 0.2,
           "mean_tracking_error": 0.25}
    out = ts.flight(row, steps_2d=40.0)
    # 2 collisions in 500 steps flown: 4 per 1,000; 60 steps against 40: +50 %
    assert out == {"tracking_error": 0.25, "steps_gap": pytest.approx(0.5),
                   "collisions_per_1000_steps": pytest.approx(4.0)}


def _one_cell_sweep(tmp_path: Path) -> Path:
    """A copy of one committed Fig. 8 cell, seed 0: its row, policy, re-evaluated row and baselines."""
    sweep = tmp_path / "fig8"
    (sweep / "runs" / CELL / "seed0").mkdir(parents=True)
    shutil.copy(FIG8 / "runs" / CELL / "seed0" / "policy.pt", sweep / "runs" / CELL / "seed0")
    for src, dst in ((FIG8, sweep), (FIG8 / "reevaluations" / TAG, sweep / "reevaluations" / TAG)):
        dst.mkdir(parents=True, exist_ok=True)
        rows = [r for r in (src / "results.jsonl").read_text().splitlines()
                if json.loads(r)["cell"] == CELL and json.loads(r)["seed"] == 0]
        (dst / "results.jsonl").write_text("\n".join(rows) + "\n")
    (sweep / "reevaluations" / TAG / "baselines").mkdir()
    shutil.copy(FIG8 / "reevaluations" / TAG / "baselines" / f"{CELL}.json",
                sweep / "reevaluations" / TAG / "baselines")
    return sweep


@pytest.mark.slow
def test_the_study_reads_the_rows_and_writes_its_files(tmp_path, capsys):
    sweep = _one_cell_sweep(tmp_path)
    out = tmp_path / "out"
    assert ts.main(["--sweep", str(sweep), "--reevaluations", TAG, "--episodes", "1",
                    "--out", str(out)]) == 0
    data = json.loads((out / "turn_share.json").read_text())
    assert [u["series"] for u in data["units"]] == ["policy3", "pursuit", "pn"]
    row = json.loads((sweep / "reevaluations" / TAG / "results.jsonl").read_text())["eval"]["3d"]
    own = json.loads((sweep / "results.jsonl").read_text())
    unit = data["units"][0]
    assert unit[TAG]["tracking_error"] == row["mean_tracking_error"]
    assert unit[TAG]["steps_gap"] == pytest.approx(
        row["mean_steps_success"] / own["eval"]["2d"]["mean_steps_success"] - 1)
    assert all(0.0 <= u["full_turn_share"] <= 1.0 for u in data["units"])
    assert "| policy3 | 1 |" in (out / "turn_share.md").read_text()


def test_a_missing_reevaluation_is_one_line_and_writes_nothing(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        ts.main(["--sweep", str(FIG8), "--reevaluations", "3d-7-nope", "--out", str(tmp_path / "o")])
    assert exit_.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--reevaluations '3d-7-nope': no rows in" in err
    assert not (tmp_path / "o").exists()
