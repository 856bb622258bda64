"""``mamtp experiment --geometry NAME``: a task preset over every cell of every figure (its
scenario fields aside), its own default output folder, and a record in experiment.json and
figN.json."""

from __future__ import annotations

import json
import math

import pytest

from mamtp.cli import main
from mamtp.experiments.run import default_out, plan
from mamtp.experiments.spec import FIGURES, PROFILES, SCENARIO_FIELDS, Geometry, figure_sweep, geometry

LITERAL = {"pursuer_speed": 1.16, "dt": 0.5, "max_turn_rate": math.pi / 5}


@pytest.fixture
def preset(tmp_path):
    path = tmp_path / "literal.toml"
    path.write_text("n_pursuers = 9\nrelative_speed = 1.3\n" + "".join(
        f"{k} = {v!r}\n" for k, v in LITERAL.items()))
    return str(path)


def test_a_geometry_sets_every_cells_task_but_not_the_figures_axes(preset):
    geo = geometry(preset)
    assert geo.name == "literal" and geo.task == LITERAL  # the scenario fields left out
    assert set(SCENARIO_FIELDS) & set(geo.task) == set()
    for name in ("fig7", "fig8", "fig9"):
        own = {c.id: c for c in figure_sweep(FIGURES[name], PROFILES["quick"]).cells}
        for cell in figure_sweep(FIGURES[name], PROFILES["quick"], geometry=geo).cells:
            assert (cell.task.pursuer_speed, cell.task.dt) == (1.16, 0.5)
            assert cell.task.max_turn_rate == pytest.approx(math.pi / 5)
            before = own[cell.id].task  # the same cells, with the same axes and the rest
            assert (cell.task.n_pursuers, cell.task.relative_speed, cell.task.allocation,
                    cell.task.max_steps) == (before.n_pursuers, before.relative_speed,
                                             before.allocation, before.max_steps)


TEAM_SIZE = ("max_steps", "avoid_radius", "apf_gamma")


def test_the_shipped_literal_preset_leaves_the_team_size_fields_to_each_cell():
    """``configs/paper_literal.toml`` states the 3v3 resolution of the team-size fields; under
    it Fig. 8 keeps its n > 6 values (1000 steps, D_cz 0.5 m, gamma 1/10; POLICY3-no its
    n <= 6 collision pair), and a preset that chooses one of them sets it everywhere."""
    geo = geometry("paper_literal")
    assert geo.task["dt"] == 0.5 and set(TEAM_SIZE) & set(geo.task) == set()
    for name in ("fig7", "fig8"):
        own = {c.id: c.task for c in figure_sweep(FIGURES[name], PROFILES["quick"]).cells}
        cells = figure_sweep(FIGURES[name], PROFILES["quick"], geometry=geo).cells
        for cell in cells:
            assert [getattr(cell.task, f) for f in TEAM_SIZE] == \
                [getattr(own[cell.id], f) for f in TEAM_SIZE]
        if name == "fig8":
            assert {(c.task.max_steps, c.task.avoid_radius, c.task.apf_gamma)
                    for c in cells} == {(1000, 0.5, 0.1), (1000, 0.7, 0.5)}
    chosen = {**geo.task, "avoid_radius": 0.6}
    cells = figure_sweep(FIGURES["fig8"], PROFILES["quick"],
                         geometry=Geometry("x", chosen)).cells
    assert {c.task.avoid_radius for c in cells if c.series != "policy3-no"} == {0.6}


def test_without_a_geometry_the_sweeps_are_unchanged_and_the_paper_profile_too():
    """The default is the project's reading: the same sweeps as before (the running paper
    profile's folder resumes)."""
    paper = PROFILES["paper"]
    with_none, _ = plan([FIGURES[f] for f in paper.covers], paper, None, None)
    plain, _ = plan([FIGURES[f] for f in paper.covers], paper, None)
    assert {k: v.to_dict() for k, v in with_none.items()} == \
        {k: v.to_dict() for k, v in plain.items()}


def test_the_default_out_names_the_geometry(preset):
    assert default_out(PROFILES["quick"], None) == "runs/experiments/quick"
    assert default_out(PROFILES["smoke"], geometry(preset)) == "runs/experiments/smoke-literal"


def test_the_geometry_is_recorded_and_a_bad_one_is_one_line(tmp_path, preset, capsys):
    from mamtp.experiments.figures import Results, figure_data
    from mamtp.experiments.run import META_FILE, folder_of
    from mamtp.sweep.driver import prepare_folder

    geo = geometry(preset)
    sweeps, _ = plan([FIGURES["fig9"]], PROFILES["smoke"], [0], geo)
    folder = folder_of(tmp_path, sweeps["fig9"])
    prepare_folder(sweeps["fig9"], folder)
    (folder / "results.jsonl").write_text("")
    (folder / META_FILE).write_text(json.dumps({"profile": "smoke", "geometry": geo.to_dict()}))
    data = figure_data(FIGURES["fig9"], Results(folder), json.loads((folder / META_FILE).read_text()))
    assert data["geometry"] == {"name": "literal", "task": LITERAL}
    assert main(["experiment", "fig9", "--geometry", "no_such_preset", "--out",
                 str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert "no_such_preset" in err and "\n" not in err and not (tmp_path / "x").exists()
