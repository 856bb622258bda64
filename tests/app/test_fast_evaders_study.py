"""The faster-evader study (``python -m mamtp.studies.fast_evaders``): every series at every
relative speed on the same episodes, the three files, one-line refusals of bad input."""

from __future__ import annotations

import json

import pytest

from mamtp.studies import fast_evaders
from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.evaluation.scripted import encircle_policy
from mamtp_mj.task import TaskConfig


@pytest.mark.slow
def test_the_study_writes_the_curve_table_and_json(tmp_path, capsys):
    out = tmp_path / "fe"
    args = ["--episodes", "2", "--seed", "100", "--out", str(out), "--policies",
            "pursuit,encircle-focus", "--set", "max_steps=30"]
    assert fast_evaders.main(args) == 0
    data = json.loads((out / "curve.json").read_text())
    assert data["speeds"] == [pytest.approx(1.0 + 0.05 * k) for k in range(11)]
    assert [s["name"] for s in data["series"]] == ["pursuit", "encircle-focus"]
    assert data["series"][1]["task"]["allocation"] == "focus"
    assert data["series"][1]["task"]["observe_rates"] is True
    point = data["series"][1]["points"][4]  # relative speed 1.2: the same as one evaluation
    task = TaskConfig(relative_speed=1.2, observe_rates=True, allocation="focus", max_steps=30)
    expect = evaluate_2d(task, encircle_policy(task), 2, seed=100)
    assert point["relative_speed"] == 1.2 and point["success_rate"] == expect["success_rate"]
    table = (out / "curve.md").read_text()
    assert "| 1.20 |" in table and "encircle-focus" in table and "seed 100" in table
    assert (out / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]  # no temporary left


@pytest.mark.parametrize(("args", "needle"), [
    (["--policies", "nonsense"], "unknown policy 'nonsense'"),
    (["--checkpoint", "fast"], "is not NAME=PATH"),
    (["--checkpoint", "fast=missing.pt"], "does not exist"),
    (["--set", "n_pursuers=0", "--policies", "pn"], "n_pursuers=0"),
    (["--set", "relative_speed=1.1"], "the study sets it"),
    (["--policies", ""], "no series"),
])
def test_bad_input_is_refused_before_any_episode(args, needle, capsys):
    with pytest.raises(SystemExit) as exc:
        fast_evaders.main(args)
    assert exc.value.code == 2 and needle in capsys.readouterr().err
