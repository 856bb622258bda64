"""mamtp experiment: the figures' sweep files and profiles, the smoke profile of one figure end
to end through the command, --plot-only from a committed fixture, and bad input.

The end-to-end test runs its Ray inside a network namespace of its own whose only interface is
the loopback (as tests/app/test_sweep.py does); nothing else here starts Ray.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from loopback import in_loopback_netns, needs_netns

from mamtp.cli import main
from mamtp.experiments.spec import FIGURES, PROFILES, Profile, figure_sweep
from mamtp.sweep.spec import Learner

FIXTURE = Path(__file__).resolve().parents[1] / "fixtures" / "experiments"
SERIES = {"policy1", "policy2", "policy3", "policy3-sample", "policy3-no", "policy1-dao",
          "policy3-dao", "matd3", "dao-matd3", "pursuit", "pn", "mamtp", "ppo"}
METRICS = ("success_rate", "mean_steps_success", "collision_rate", "timeout_rate")




def check_figure_files(out: Path, name: str, profile: str, n_x: int) -> dict:
    """The three files of a figure exist, the JSON has the issue's keys, the PNG is not blank."""
    data = json.loads((out / f"{name}.json").read_text())
    assert set(data) == {"figure", "profile", "seeds", "commit", "x", "series",
                         "dao_engaged_fraction", "verdicts"}
    assert data["figure"] == name and data["profile"] == profile
    assert set(data["x"]) == {"field", "values"} and len(data["x"]["values"]) == n_x
    metrics = (*METRICS, "return_per_pursuer") if name == "fig10" else METRICS
    for series in data["series"]:
        assert series["name"] in SERIES and series["sim"] in ("2d", "3d")
        assert set(series) - {"source"} == {"name", "sim", "n_episodes", *metrics}
        assert len(series["n_episodes"]["total"]) == len(series["n_episodes"]["per_seed"]) == n_x
        for metric in metrics:
            keys = {"mean", "std", "ci95", "n_seeds"} | (
                {"wilson95"} if metric.endswith("_rate") else set())
            assert set(series[metric]) == keys
            assert all(len(series[metric][k]) == n_x for k in keys)
    assert "| series | sim |" in (out / f"{name}.md").read_text()
    from PIL import Image

    pixels = np.asarray(Image.open(out / f"{name}.png").convert("L"), dtype=float)
    assert pixels.shape[1] > 600 and pixels.var() > 100  # drawn, not a blank canvas
    return data


# ---- the figures' files and profiles (no Ray) ----
def test_every_figure_resolves_under_every_profile_that_covers_it_with_the_papers_settings():
    for profile in PROFILES.values():
        for figure in FIGURES.values():
            if profile.covers is not None and figure.name not in profile.covers:
                with pytest.raises(ValueError, match=f"covers only .* not {figure.name}$"):
                    figure_sweep(figure, profile)
                continue
            sweep = figure_sweep(figure, profile)
            names = {c.series for c in sweep.cells}
            assert names <= SERIES and ("mamtp" in names) == (profile.name != "paper")
            for cell in sweep.cells:
                shipped = cell.series == "mamtp"
                assert cell.task.observe_rates == shipped and cell.train.pn_prior == shipped
                if cell.learner is Learner.PPO:
                    assert figure.name in ("fig9", "fig12") and cell.ppo.timesteps >= 1
                    continue
                # issue 33: the paper's basic algorithm is MATD3; DAO-MATD3 only where the
                # series says so (-dao, dao-matd3) and in our shipped configuration (mamtp)
                dao = shipped or cell.series.endswith("-dao") or cell.series == "dao-matd3"
                assert cell.train.algo == ("dao-matd3" if dao else "matd3"), cell.id
    as_is = Profile("as-is", "the files as they stand")
    fig8 = {c.id: c for c in figure_sweep(FIGURES["fig8"], as_is).cells}
    no, sample = fig8["policy3-no,n_pursuers=9,n_evaders=9"], fig8["policy3-sample,n_pursuers=9,n_evaders=9"]
    assert (no.task.avoid_radius, no.task.apf_gamma) == (0.7, 0.5)
    assert (sample.task.avoid_radius, sample.task.apf_gamma, sample.task.max_steps) == (0.5, 0.1, 1000)
    assert no.train.episodes == 15000 and no.task.allocation == "policy3-no"
    assert figure_sweep(FIGURES["fig10"], PROFILES["quick"]).to_dict() == \
        figure_sweep(FIGURES["fig11"], PROFILES["quick"]).to_dict()  # one sweep for both


COMMITTED = Path(__file__).resolve().parents[2] / "results" / "experiments"


@pytest.mark.parametrize("name", [f for f in FIGURES])
def test_each_committed_quick_figure_is_resumed_by_its_sweep_unchanged(name):
    """Rerunning ``mamtp experiment FIG`` on the committed folder draws it again: the figure's
    quick sweep has the cells and evaluation settings its folder was flown with (the safety
    layer pinned in the figure's file, whatever the current default)."""
    import tomllib

    from mamtp.experiments.run import folder_of
    from mamtp.sweep.spec import changed_cells

    sweep = figure_sweep(FIGURES[name], PROFILES["quick"])
    folder = folder_of(COMMITTED, sweep)
    assert changed_cells(tomllib.loads((folder / "sweep.toml").read_text()), sweep) == []


def test_the_paper_profile_is_one_sweep_of_the_dao_cells_with_the_papers_stated_settings():
    """Figs. 10 to 12 under ``paper``: one sweep, 3v3 at 1.0, POLICY3 and POLICY1 with MATD3 and
    DAO-MATD3, 10,000 episodes, batch 1024, lr 1e-3, gamma 0.95, replay 1e5, epsilon 100."""
    from mamtp.experiments.run import plan

    paper = PROFILES["paper"]
    sweeps, of = plan([FIGURES[f] for f in paper.covers], paper, None)
    assert set(of.values()) == set(sweeps) == {"paper_3v3_v1.0"}
    cells = {c.series: c for c in sweeps["paper_3v3_v1.0"].cells}
    assert set(cells) == {"policy3", "policy1", "policy3-dao", "policy1-dao"}
    for series, cell in cells.items():
        t = cell.train
        assert (cell.task.n_pursuers, cell.task.n_evaders, cell.task.relative_speed) == (3, 3, 1.0)
        assert cell.task.allocation == series.split("-")[0]
        assert t.algo == ("dao-matd3" if series.endswith("-dao") else "matd3")
        assert (t.episodes, t.batch_size, t.actor_lr, t.critic_lr) == (10000, 1024, 1e-3, 1e-3)
        assert (t.gamma, t.replay_size, t.dao_epsilon) == (0.95, 100_000, 100)
    assert sweeps["paper_3v3_v1.0"].settings.episodes_3d == 100
    assert sweeps["paper_3v3_v1.0"].settings.safety == "off"  # as the running folder was begun


def test_the_quick_profile_is_estimated_to_fit_six_hours_on_two_cores(tmp_path):
    from mamtp.experiments.run import estimate, pending, plan

    sweeps, _ = plan(list(FIGURES.values()), PROFILES["quick"], None)
    units = pending(sweeps, tmp_path)
    assert len(units) == sum(len(s.units()) for s in sweeps.values())
    assert estimate(units) / 2 <= 6 * 3600


def test_the_time_model_steps_factor_by_learner_and_its_cap():
    """Per episode: 80 steps per pursuer, x 1.6 for the paper's learners, x 0.85 with a prior,
    capped at max_steps (numbers derived by hand from the model's constants)."""
    from dataclasses import replace

    from mamtp.experiments.spec import _steps

    cells = {c.id: c for c in figure_sweep(FIGURES["fig9"], PROFILES["quick"]).cells}
    paper, ours = cells["policy3,relative_speed=1.0"], cells["mamtp,relative_speed=1.0"]
    assert _steps(paper) == pytest.approx(80 * 3 * 1.6) and _steps(ours) == pytest.approx(80 * 3 * 0.85)
    assert _steps(cells["ppo,relative_speed=1.0"]) == pytest.approx(80 * 3)
    assert _steps(replace(paper, task=replace(paper.task, max_steps=300))) == 300


def test_every_learner_has_a_cost_model_and_the_estimates_follow_its_policies():
    """One cost model per learner of mamtp.training.learners; a unit evaluates each policy file its
    learner keeps (MATD3: final and best, PPO: final) and its snapshots (PPO: none)."""
    from dataclasses import replace

    from mamtp.training.learners import Learner

    from mamtp.experiments.spec import LEARNER_COSTS, _eval_s, unit_cost_s

    assert set(LEARNER_COSTS) == set(Learner)
    sweep = figure_sweep(FIGURES["fig9"], PROFILES["quick"])
    cells = {c.id: c for c in sweep.cells}
    paper, ppo = cells["policy3,relative_speed=1.0"], cells["ppo,relative_speed=1.0"]
    best, no_best = (replace(sweep, settings=replace(sweep.settings, evaluate_best=b))
                     for b in (True, False))
    s = sweep.settings
    one_policy = _eval_s(paper, s.episodes_2d, s.episodes_3d, s.evaluate)
    assert unit_cost_s(best, paper) - unit_cost_s(no_best, paper) == pytest.approx(one_policy)
    assert unit_cost_s(best, ppo) == unit_cost_s(no_best, ppo)
    assert LEARNER_COSTS[Learner.PPO].snapshots(ppo) == 0
    assert LEARNER_COSTS[Learner.MATD3].snapshots(paper) == \
        paper.train.episodes // paper.train.eval_every + 1


# ---- the smoke profile of one figure, end to end through the command ----
@needs_netns
@pytest.mark.slow
@pytest.mark.mujoco
def test_the_smoke_profile_of_fig10_runs_draws_and_resumes(tmp_path, capsys):
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "mamtp.cli", "experiment", "fig10", "--profile", "smoke",
           "--out", str(out), "--workers", "2"]
    proc = subprocess.run(in_loopback_netns(cmd), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-800:]
    assert "3 of 3 units to run" in proc.stderr and "core-minute" in proc.stderr
    data = check_figure_files(out, "fig10", "smoke", 2)
    assert data["x"] == {"field": "episode", "values": [2, 4]} and data["seeds"] == [0]
    pairs = {(s["name"], s["sim"]) for s in data["series"]}
    assert pairs == {(n, sim) for n in ("matd3", "dao-matd3", "mamtp", "pursuit", "pn")
                     for sim in ("2d", "3d")}
    returns = data["series"][0]["return_per_pursuer"]["mean"]
    assert len(returns[0]) == 3  # one mean per pursuer
    folder = out / "sweeps" / "fig10_11"
    assert json.loads((folder / "experiment.json").read_text())["profile"] == "smoke"
    # fig11 is the same sweep: nothing runs again (and no Ray starts), its figure is drawn
    assert main(["experiment", "fig11", "--profile", "smoke", "--out", str(out)]) == 0
    assert "0 of 3 units to run" in capsys.readouterr().err
    check_figure_files(out, "fig11", "smoke", 2)


# ---- --plot-only from the committed fixture ----
@pytest.mark.slow
def test_plot_only_draws_from_the_committed_fixture(tmp_path):
    out = tmp_path / "out"
    shutil.copytree(FIXTURE, out)
    assert main(["experiment", "fig9", "--plot-only", "--profile", "smoke", "--out", str(out)]) == 0
    data = check_figure_files(out, "fig9", "smoke", 2)
    assert data["x"] == {"field": "task.relative_speed", "values": [0.8, 1.2]}
    assert data["seeds"] == [0, 1] and data["commit"]
    by = {(s["name"], s["sim"]): s for s in data["series"]}
    assert set(by) == {(n, sim) for n in ("policy1", "policy2", "policy3", "mamtp", "ppo",
                                          "pursuit", "pn") for sim in ("2d", "3d")}
    rows = [json.loads(line) for line in
            (out / "sweeps" / "fig9" / "results.jsonl").read_text().splitlines()]
    mine = [r["eval"]["2d"]["success_rate"] for r in rows if r["cell"] == "mamtp,relative_speed=0.8"]
    assert by[("mamtp", "2d")]["success_rate"]["mean"][0] == pytest.approx(np.mean(mine))
    assert by[("mamtp", "2d")]["success_rate"]["std"][0] == pytest.approx(np.std(mine, ddof=1))
    half = 12.706204736174707 * np.std(mine, ddof=1) / np.sqrt(2)  # t(0.975, 1), two seeds
    assert by[("mamtp", "2d")]["success_rate"]["ci95"][0] == pytest.approx(
        [np.mean(mine) - half, np.mean(mine) + half], abs=2e-6)
    assert by[("mamtp", "2d")]["n_episodes"]["per_seed"][0] == [3, 3]
    assert by[("mamtp", "3d")]["n_episodes"]["total"] == [2, 2]
    assert by[("pursuit", "3d")]["success_rate"]["std"] == [0.0, 0.0]  # evaluated once per point
    assert not (out / "sweeps" / "fig9" / "runs").exists()  # nothing was trained


# ---- bad input: one line, exit code 2, before any work ----
@pytest.mark.parametrize(("args", "needle"), [
    (["fig13"], "invalid choice: 'fig13'"),
    (["fig7", "--profile", "fast"], "invalid choice: 'fast'"),
    (["fig7", "--seeds", "0,x"], "comma-separated non-negative integers"),
    (["fig7", "--workers", "0"], "must be at least 1"),
    (["fig9", "--plot-only"], "no results for fig9"),
])
def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys, args, needle):
    code = main(["experiment", *args, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and needle in err and "\n" not in err and "Traceback" not in err


def test_an_out_that_is_a_file_is_refused(tmp_path, capsys):
    path = tmp_path / "file"
    path.write_text("")
    assert main(["experiment", "fig7", "--profile", "smoke", "--out", str(path)]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_ppo_without_stable_baselines3_names_the_extra(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # as if not installed
    assert main(["experiment", "fig9", "--profile", "smoke", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install -e .[sb3]" in err and "\n" not in err
    assert not (tmp_path / "sweeps" / "fig9" / "results.jsonl").exists()  # nothing ran


def test_curve_evaluations_are_filed_under_the_multiple_of_eval_every_they_fell_due_at(tmp_path):
    """Seeds evaluate a few episodes late, each differently (64 envs finish together): the
    curve's x is the nominal episode, so each point holds every seed."""
    from mamtp.experiments.figures import _curve_reports

    run = tmp_path / "runs" / "matd3" / "seed0"
    run.mkdir(parents=True)
    rows = [(64, 0.5), (80, 0.6), (81, 0.7), (139, 0.8), (400, 0.9)]
    run.joinpath("metrics.csv").write_text("episode,success_rate\n" + "".join(
        f"{e},{s}\n" for e, s in rows))

    class Res:  # the two things _curve_reports reads of a Results
        folder = tmp_path
        cells = {"matd3": {"train": {"eval_every": 40}}}

    row = {"cell": "matd3", "seed": 0,
           "snapshots": {"41": {"3d": {"success_rate": 0.1}}, "123": {"3d": {"success_rate": 0.2}}}}
    two_d = _curve_reports(Res(), row, "2d")
    assert sorted(two_d) == [40, 80, 120, 400]
    assert two_d[80]["success_rate"] == 0.7  # of two evaluations in one bucket, the later
    assert two_d[40]["success_rate"] == 0.5 and two_d[120]["success_rate"] == 0.8
    three_d = _curve_reports(Res(), row, "3d")
    assert {k: v["success_rate"] for k, v in three_d.items()} == {40: 0.1, 120: 0.2}


def test_the_time_model_scales_training_with_the_batch_as_measured():
    """Batch 256 is the measured rate (factor 1); batch 1024 costs the measured 2.74 times per
    step; the factor is linear in the batch in between (the updates' share grows with it)."""
    from dataclasses import replace

    from mamtp.sweep.cost import _batch_factor

    cell = figure_sweep(FIGURES["fig9"], PROFILES["quick"]).cells[0]
    with_batch = [replace(cell, train=replace(cell.train, batch_size=b)) for b in (256, 640, 1024)]
    assert [_batch_factor(c) for c in with_batch] == pytest.approx([1.0, 1.87, 2.74])


def test_the_paper_profiles_sweep_draws_fig10_from_policy3_and_fig12_at_one_speed(tmp_path):
    """Under ``paper`` Fig. 10 and 11 draw policy3 as MATD3 and policy3-dao as DAO-MATD3 (not
    the POLICY1 series) from the trainings' metrics.csv, and Fig. 12 its 1.0 column."""
    from mamtp.experiments.figures import write_figure
    from mamtp.experiments.run import plan
    from mamtp.sweep.driver import prepare_folder
    from mamtp.sweep.records import write_rows

    paper = PROFILES["paper"]
    sweeps, _ = plan([FIGURES[f] for f in paper.covers], paper, [0, 1])
    sweep = sweeps["paper_3v3_v1.0"]
    folder = tmp_path / "sweeps" / "paper_3v3_v1.0"
    prepare_folder(sweep, folder)
    report = {"success_rate": 0.5, "mean_steps_success": 80.0, "collision_rate": 0.0,
              "timeout_rate": 0.5, "episodes": 4, "per_pursuer_return": [1.0, 2.0, 3.0]}
    rows = []
    for k, (cell, seed) in enumerate(sweep.units()):
        run = folder / "runs" / cell.id / f"seed{seed}"
        run.mkdir(parents=True)
        run.joinpath("metrics.csv").write_text(
            "episode,env_steps,updates,success_rate,timeout_rate,return_p0,return_p1,return_p2\n"
            f"100,6400,0,{k / 10},0.5,1,2,3\n200,12800,0,{k / 10 + 0.05},0.4,1,2,3\n")
        rows.append({"cell": cell.id, "seed": seed, "series": cell.series, "status": "done",
                     "eval": {"2d": report, "3d": report}, "baselines": {}})
    write_rows(folder / "results.jsonl", rows)
    write_figure(FIGURES["fig10"], folder, tmp_path, {"profile": "paper"})
    data = json.loads((tmp_path / "fig10.json").read_text())
    drawn = {(s["name"], s.get("source"), s["sim"]) for s in data["series"]}
    assert drawn == {("matd3", "policy3", "2d"), ("dao-matd3", "policy3-dao", "2d")}
    assert data["x"]["values"] == [100, 200]
    by = {s["name"]: s for s in data["series"]}
    units = [c.series for c, _ in sweep.units()]
    k3 = [k for k, s in enumerate(units) if s == "policy3"]
    assert by["matd3"]["success_rate"]["mean"][0] == pytest.approx(sum(k3) / 10 / len(k3))
    assert by["matd3"]["n_episodes"]["per_seed"][0] == [100, 100]  # eval_episodes each
    write_figure(FIGURES["fig12"], folder, tmp_path, {"profile": "paper"})
    data = json.loads((tmp_path / "fig12.json").read_text())
    assert data["x"]["values"] == [1.0]
    assert {s["name"] for s in data["series"]} == {"policy3", "policy3-dao", "policy1",
                                                   "policy1-dao"}
    assert {(v["a"], v["b"]) for v in data["verdicts"]} >= {("policy3-dao", "policy3"),
                                                           ("policy1-dao", "policy1")}
