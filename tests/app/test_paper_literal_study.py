"""The study of the two readings of the paper's scale (``python -m mamtp.studies.paper_literal``):
every reading x allocation x team on the same 2D episodes, the files, one-line refusals."""

from __future__ import annotations

import json

import pytest

from mamtp.studies import paper_literal
from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.task import TaskConfig


def test_the_readings_are_the_presets_at_0_116_m_and_0_116_r_per_step():
    for reading, per_step in (("project", 0.116), ("literal", 0.58), ("literal-5.8", 0.58)):
        task = paper_literal.reading_task(reading, "policy1", 4)
        assert task.pursuer_speed * task.dt == pytest.approx(per_step), reading
        assert (task.n_pursuers, task.n_evaders, task.relative_speed) == (4, 4, 0.8)
    assert paper_literal.reading_task("literal", "policy3", 2).dt == 0.5


@pytest.mark.slow
def test_the_study_writes_every_cell_of_the_grid(tmp_path):
    out = tmp_path / "pl"
    assert paper_literal.main(["--episodes", "3", "--points-3d", "", "--out", str(out)]) == 0
    data = json.loads((out / "readings.json").read_text())
    cells = [(r["reading"], r["allocation"], r["n"]) for r in data["rows"]]
    assert cells == [(r, a, n) for r in paper_literal.READINGS for a in ("policy1", "policy3")
                     for n in (2, 3, 4, 6)]
    row = next(r for r in data["rows"] if r["reading"] == "literal-5.8" and r["n"] == 4
               and r["allocation"] == "policy1")
    task = TaskConfig(n_pursuers=4, n_evaders=4, relative_speed=0.8, allocation="policy1",
                      pursuer_speed=5.8)
    expect = evaluate_2d(task, pure_pursuit_policy(task), 3, seed=0)
    assert row["collision_rate"] == expect["collision_rate"]
    assert row["mean_steps_success"] == expect["mean_steps_success"]
    md = (out / "readings.md").read_text()
    assert "| literal | policy3 | 6 | 2d | 3 |" in md and "--episodes 3" in md


@pytest.mark.parametrize(("args", "needle"), [
    (["--points-3d", "literal:policy1"], "is not READING:ALLOCATION:N"),
    (["--points-3d", "literally:policy1:3"], "unknown reading 'literally'"),
    (["--points-3d", "literal:policy9:3"], "policy9"),
    (["--episodes", "0"], "need counts >= 1"),
])
def test_bad_input_is_refused_before_any_episode(args, needle, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        paper_literal.main([*args, "--out", str(tmp_path / "never")])
    assert exc.value.code == 2 and needle in capsys.readouterr().err
    assert not (tmp_path / "never").exists()
