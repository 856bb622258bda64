"""``mamtp experiment FIG --reevaluate``: a tiny sweep folder (one cell, two seeds, trained here
without Ray) evaluated again. With the sweep's own settings and episode counts the
re-evaluation reproduces the sweep's rows to the last digit, in one process and in two; it
resumes (finished evaluations are skipped), and its figure carries the settings, the episodes
and the 3D - 2D gap."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from mamtp.experiments.reevaluate import (
    jobs_of,
    pending_jobs,
    read_sweep,
    reevaluate,
    settings_for,
    target,
)
from mamtp.experiments.spec import FIGURES, PROFILES, figure_sweep
from mamtp.experiments.targets import transfer_targets
from mamtp.sweep.records import latest, read_rows

CELL = "policy3-dao,relative_speed=0.8"


@pytest.fixture(scope="module")
def sweep_folder(tmp_path_factory) -> Path:
    """``out/sweeps/fig12/``: Fig. 12's smoke cell policy3-dao at 0.8 (with its baselines),
    seeds 0 and 1, 3 2D and 2 MuJoCo evaluation episodes, trained and evaluated in process."""
    from mamtp.sweep.driver import prepare_folder, units_of
    from mamtp.sweep.records import write_outputs
    from mamtp.sweep.unit import run_cell, store_returned_files

    sweep = figure_sweep(FIGURES["fig12"], PROFILES["smoke"], seeds=[0, 1])
    sweep = replace(sweep, cells=[c for c in sweep.cells if c.id == CELL],
                    settings=replace(sweep.settings, episodes_3d=2))
    folder = tmp_path_factory.mktemp("reeval") / "out" / "sweeps" / "fig12"
    prepare_folder(sweep, folder)
    rows = run_cell(units_of(sweep, folder))
    for row in rows:
        store_returned_files(row, folder)
    assert all(r["status"] == "done" for r in rows), [r["error"] for r in rows]
    write_outputs(folder, sweep.settings.name, [CELL], rows)
    return folder


def _own(folder: Path):
    """The sweep's own settings: its episode counts and its safety layer (Fig. 12's file pins
    the one its committed runs were flown with)."""
    own = read_sweep(folder)[0]
    return settings_for(own, None, own["episodes_2d"], own["safety"])


@pytest.mark.mujoco
def test_a_reevaluation_with_the_sweeps_settings_reproduces_its_rows_exactly(sweep_folder):
    es = _own(sweep_folder)
    assert (es.episodes_3d, es.episodes_2d, es.sensors, es.eval_seed) == (2, 3, "rtk", 0)
    assert len(jobs_of(sweep_folder, es)) == 3  # two policies and the cell's baselines
    assert reevaluate(sweep_folder, es, workers=1, progress=False) == 0
    own = latest(read_rows(sweep_folder / "results.jsonl"))
    again = latest(read_rows(target(sweep_folder, es) / "results.jsonl"))
    assert set(again) == set(own) == {(CELL, 0), (CELL, 1)}
    for key, row in own.items():
        assert again[key]["eval"] == row["eval"]  # every report, to the last digit
    baselines = json.loads((target(sweep_folder, es) / "baselines" / f"{CELL}.json").read_text())
    assert baselines == own[CELL, 0]["baselines"] and set(baselines) == {"pursuit", "pn"}
    assert pending_jobs(sweep_folder, es) == []  # a rerun has nothing left to do
    meta = json.loads((target(sweep_folder, es) / "reevaluation.json").read_text())
    assert meta["settings"] == es.to_dict()


@pytest.mark.mujoco
@pytest.mark.slow
def test_a_reevaluation_resumes_and_two_processes_give_the_same_rows(sweep_folder):
    es = settings_for(read_sweep(sweep_folder)[0], 3, None)  # MuJoCo only, 3 episodes
    assert es.tag() == "3d-3-rtk-cbf100" and es.sims == ["3d"]
    assert reevaluate(sweep_folder, es, workers=1, progress=False) == 0
    path = target(sweep_folder, es) / "results.jsonl"
    first = latest(read_rows(path))
    assert all(r["eval"]["3d"]["episodes"] == 3 and set(r["eval"]) == {"3d"}
               for r in first.values())
    path.write_text(path.read_text().splitlines()[0] + "\n")  # as if killed after one unit
    (target(sweep_folder, es) / "baselines" / f"{CELL}.json").unlink()
    assert len(pending_jobs(sweep_folder, es)) == 2
    assert reevaluate(sweep_folder, es, workers=2, progress=False) == 0
    assert latest(read_rows(path)) == first


@pytest.mark.mujoco
def test_the_reevaluated_figure_records_its_settings_and_the_gap(sweep_folder, capsys):
    from mamtp.cli import main

    out = sweep_folder.parents[1]
    code = main(["experiment", "fig12", "--profile", "smoke", "--seeds", "0,1", "--out", str(out),
                 "--reevaluate", "--episodes-3d", "2", "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 0 and "evaluations to run; estimated" in err
    data = json.loads((out / "reevaluations" / "3d-2-rtk-cbf100" / "fig12.json").read_text())
    assert data["reevaluation"]["settings"] == {"episodes_3d": 2, "episodes_2d": None,
                                                "sensors": "rtk", "eval_seed": 0, "safety": "cbf100"}
    assert data["reevaluation"]["commit"] == data["commit"] or data["reevaluation"]["commit"]
    by = {(s["name"], s["sim"]): s for s in data["series"]}
    assert by["policy3-dao", "3d"]["n_episodes"]["per_seed"][0] == [2, 2]
    gap = next(g for g in data["gap_3d_2d"] if g["name"] == "policy3-dao"
               and g["metric"] == "success_rate")["gap"][0]
    two, three = (by["policy3-dao", s]["success_rate"]["mean"][0] for s in ("2d", "3d"))
    assert gap == pytest.approx(three - two, abs=1e-6)
    md = (out / "reevaluations" / "3d-2-rtk-cbf100" / "fig12.md").read_text()
    assert "## gap_3d_2d" in md and "## transfer_targets" in md
    # the targets, per series and point, as transfer_targets computes them on its own series
    speeds = data["x"]["values"]  # Fig. 12's x is the relative speed
    assert data["transfer_targets"] == transfer_targets(data["series"], speeds)
    assert {t["name"] for t in data["transfer_targets"]} >= {"policy3-dao", "pursuit"}
    for t in data["transfer_targets"]:  # success and steps only at 0.8 and 0.9
        assert all(t[check][k] is None for check in ("success", "steps")
                   for k, v in enumerate(speeds) if v not in (0.8, 0.9))
        assert set(t["collision"]) <= {"met", "missed", None}
    dao = next(t for t in data["transfer_targets"] if t["name"] == "policy3-dao")
    assert None not in dao["collision"]  # both sims evaluated at every point


def test_episodes_without_reevaluate_and_a_missing_folder_are_one_line(tmp_path, capsys):
    from mamtp.cli import main

    assert main(["experiment", "fig9", "--episodes-3d", "5", "--out", str(tmp_path)]) == 2
    assert "go with --reevaluate" in capsys.readouterr().err
    assert main(["experiment", "fig9", "--reevaluate", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "no sweep results in" in err and "\n" not in err
    assert not (tmp_path / "reevaluations").exists()


def test_the_safety_filter_is_a_setting_of_the_reevaluation_and_names_its_folder():
    """Default: the current default filter; ``off`` asked: its own folder and unit settings; a
    bad name is one line naming it."""
    sweep = {"episodes_3d": 20, "sensors": "rtk", "eval_seed": 0, "safety": "off"}
    assert settings_for(sweep, None, None).safety == "cbf100"
    off = settings_for(sweep, 100, None, "off")
    assert off.tag() == "3d-100-rtk-off" and off.unit_settings(sweep)["safety"] == "off"
    with pytest.raises(ValueError, match="safety='nope' is not allowed: one of off, cbf, cbf100"):
        settings_for(sweep, None, None, "nope")


def test_the_reevaluation_record_keeps_every_figure_and_the_commits_that_evaluated(tmp_path):
    from mamtp.experiments.reevaluate import EvalSettings, merged_meta

    path, es = tmp_path / "reevaluation.json", EvalSettings(100, None, "rtk", 0)
    first = merged_meta(path, es, {"figures": ["fig10"], "commit": "aaa"}, ran=True)
    path.write_text(json.dumps(first))
    second = merged_meta(path, es, {"figures": ["fig11"], "commit": "bbb"}, ran=False)
    assert second["figures"] == ["fig10", "fig11"] and second["settings"] == es.to_dict()
    assert second["commits"] == ["aaa"] and second["commit"] == "aaa"  # bbb evaluated nothing
    path.write_text(json.dumps(second))
    third = merged_meta(path, es, {"figures": ["fig10"], "commit": "ccc"}, ran=True)
    assert third["commits"] == ["aaa", "ccc"] and third["commit"] == "ccc"


def test_a_reevaluated_curve_figure_tables_its_finals_with_their_episodes():
    from mamtp.experiments.figures import METRICS, _final_table

    def stats(mean: float) -> dict:
        return {"mean": [mean], "std": [0.01], "ci95": [[mean - 0.02, mean + 0.02]],
                "wilson95": [[mean - 0.05, mean + 0.05]], "n_seeds": [3]}

    final = {"name": "matd3", "sim": "3d", **{m: stats(0.5) for m in METRICS},
             "n_episodes": {"per_seed": [[100, 100, 100]], "total": [300]}}
    lines = _final_table({"final": [final]})
    assert lines[0] == "## final"
    row = next(line for line in lines if line.startswith("| matd3 |"))
    assert row.endswith("| 100/100/100 (300) |") and "0.500 ± 0.010 [0.480, 0.520]" in row
    assert _final_table({}) == []  # a grid figure has none
