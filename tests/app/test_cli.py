"""The mamtp command line: eval JSON, tables, one-line errors with exit code 2."""

from __future__ import annotations

import argparse
import json
import math

import pytest

from mamtp.cli import main
from mamtp_mj.evaluation.intervals import wilson


def test_eval_pursuit_json_has_the_documented_keys(capsys):
    code = main(["eval", "--policy", "pursuit", "--task", "default", "--episodes", "8",
                 "--seed", "3", "--json", "--set", "relative_speed=0.8"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("episodes", "success_rate", "mean_steps_success", "collision_rate",
                "timeout_rate", "per_pursuer_return"):
        assert key in out
    assert out["episodes"] == 8 and len(out["per_pursuer_return"]) == 3
    total = out["success_rate"] + out["collision_rate"] + out["timeout_rate"]
    assert total == pytest.approx(1.0)


def test_eval_pn_turns_on_the_rates_and_matches_the_python_call(capsys):
    from mamtp_mj.evaluation.episodes import evaluate_2d
    from mamtp_mj.evaluation.scripted import proportional_navigation_policy
    from mamtp_mj.task import TaskConfig

    assert main(["eval", "--policy", "pn", "--episodes", "6", "--seed", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    task = TaskConfig(observe_rates=True)
    expect = evaluate_2d(task, proportional_navigation_policy(task), 6, seed=2)
    assert out["success_rate"] == expect["success_rate"]
    assert out["mean_steps_success"] == pytest.approx(expect["mean_steps_success"])


def test_eval_is_reproducible_and_prints_a_table(capsys):
    args = ["eval", "--policy", "pursuit", "--episodes", "4", "--seed", "5", "--json"]
    main(args)
    first = capsys.readouterr().out
    main(args)
    assert capsys.readouterr().out == first
    assert main(["eval", "--policy", "pursuit", "--episodes", "2"]) == 0
    assert "success_rate" in capsys.readouterr().out


@pytest.mark.parametrize(("args", "needle"), [
    (["--set", "relative_speed=5"], "relative_speed=5"),
    (["--set", "evader_path=spiral"], "evader_path='spiral'"),
    (["--task", "missing.toml"], "missing.toml"),
    (["--set", "nonsense=1"], "unknown task key 'nonsense'"),
])
def test_bad_input_is_one_line_and_exit_code_2(capsys, args, needle):
    code = main(["eval", "--policy", "pursuit", "--episodes", "1", *args])
    err = capsys.readouterr().err.strip()
    assert code == 2 and needle in err and "\n" not in err and "Traceback" not in err


@pytest.mark.slow
@pytest.mark.parametrize(("name", "keys"), [
    ("env2d", ["env_steps_per_s_3v3_b1024", "policy3_us_9v9"]),
    pytest.param("mujoco", ["mujoco_rtf_3v3", "mujoco_rtf_3v3_no_sensors", "mujoco_rtf_9v9"],
                 marks=pytest.mark.mujoco),
    pytest.param("controller", ["controller_us_per_quad", "controller_us_per_quad_single"],
                 marks=pytest.mark.mujoco),
    pytest.param("safety", ["safety_filter_over_step", "safety_cbf100_over_step"],
                 marks=pytest.mark.mujoco),
])
def test_bench_quick_prints_json_with_its_headline_keys(capsys, name, keys):
    import torch

    threads = torch.get_num_threads()
    assert main(["bench", name, "--quick", "--json"]) == 0
    assert torch.get_num_threads() == threads  # a bench's own thread settings stay its own
    out = json.loads(capsys.readouterr().out)
    for key in keys:
        assert isinstance(out[key], (int, float)) and out[key] > 0
    if name == "mujoco":
        _check_mujoco_figures(out)


def _check_mujoco_figures(out: dict) -> None:
    """What ``mamtp bench mujoco`` reports: finite rates, the simulated rates, and each team's
    best batch's fraction where it says."""
    for key in ("mujoco_rtf_3v3", "mujoco_rtf_3v3_no_sensors", "mujoco_rtf_9v9",
                "mujoco_rtf_9v9_no_sensors", "physics_steps_per_s_3v3", "physics_timestep"):
        assert math.isfinite(out[key]) and out[key] > 0, key
    assert out["physics_timestep"] == 0.002 and out["imu_rate_hz"] == 500.0
    assert out["physics_steps_per_s_3v3"] * 0.002 == pytest.approx(out["mujoco_rtf_3v3"])
    for team in ("3v3", "9v9"):
        best = out[f"eval3d_best_batch_{team}"]
        assert out[f"eval3d_physics_fraction_{team}"] == out[f"eval3d_physics_fraction_{team}_b{best}"]
        assert out[f"eval3d_physics_fraction_{team}_threads2"] > 0
        assert out[f"eval3d_episodes_per_s_{team}"] > 0
        assert out[f"eval3d_episodes_per_s_{team}_threads2"] > 0


@pytest.mark.mujoco
@pytest.mark.slow
def test_eval_3d_and_sim2sim_write_their_json_and_png(capsys, tmp_path):
    base = ["--policy", "pursuit", "--episodes", "2", "--seed", "1", "--set", "max_steps=6",
            "--set", "relative_speed=0.8"]
    assert main(["eval", "--sim", "3d", "--sensors", "ideal", "--json", *base]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["sim"] == "3d" and out["timeout_rate"] == 1.0 and "mean_altitude_error" in out
    assert main(["sim2sim", "--json", "--out", str(tmp_path), *base]) == 0
    result = json.loads(capsys.readouterr().out)
    assert set(result) >= {"2d", "3d", "diff"}
    assert result["diff"]["timeout_rate"] == result["3d"]["timeout_rate"] - result["2d"]["timeout_rate"]
    for sim in ("2d", "3d"):  # every episode times out at 6 steps: Wilson of 2 in 2 and 0 in 2
        assert result["ci95"][sim]["timeout_rate"] == pytest.approx(list(wilson(2, 2)))
        assert result["ci95"][sim]["success_rate"] == pytest.approx(list(wilson(0, 2)))
        assert result["ci95"][sim]["mean_steps_success"] is None
    assert json.loads((tmp_path / "sim2sim.json").read_text())["episodes"] == 2
    assert (tmp_path / "sim2sim.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.mujoco
@pytest.mark.slow
def test_render_3d_from_a_fresh_process_without_mujoco_gl(tmp_path):
    """`mamtp render` picks EGL by itself (nothing set in the environment) and writes an mp4."""
    import os
    import subprocess
    import sys

    import imageio.v2 as imageio

    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    out = tmp_path / "ep.mp4"
    proc = subprocess.run(
        [sys.executable, "-m", "mamtp.cli", "render", "--policy", "pursuit", "--out", str(out),
         "--set", "max_steps=3", "--sensors", "ideal"],
        env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-500:]
    assert "render 3d" in proc.stderr  # a progress bar over the policy steps
    reader = imageio.get_reader(out)
    assert reader.count_frames() >= 10 and reader.get_data(0).shape == (480, 640, 3)
    reader.close()


# ---- one-line errors, checked before any work ----
@pytest.mark.parametrize(("args", "needle"), [
    (["eval", "--seed", "-5"], "argument --seed: -5 is not allowed: must be at least 0"),
    (["eval", "--episodes", "-1"], "argument --episodes: -1 is not allowed: must be at least 1"),
    (["eval", "--policy", "pn", "--checkpoint", "x.pt"], "not allowed with argument --policy"),
    (["eval", "--sensors", "perfect"], "argument --sensors: invalid choice: 'perfect'"),
    (["render", "--out", "video.gif"], "must name an .mp4 file"),
    (["eval", "--sim", "3d", "--safety", "cfb"], "--safety 'cfb' is not allowed: one of off, cbf, cbf100"),
    (["sim2sim", "--safety", "cfb"], "--safety 'cfb' is not allowed: one of off, cbf, cbf100"),
    (["eval", "--safety", "cbf"], "--safety cbf is for --sim 3d: the 2D model has no quads"),
    (["frobnicate"], "invalid choice: 'frobnicate'"),
])
def test_argument_errors_are_one_line_naming_the_flag(capsys, args, needle):
    code = main(args)
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2 and needle in err and "\n" not in err and "usage:" not in err
    assert err.startswith("mamtp")
    assert captured.out == ""  # nothing ran: no table, no progress bar


@pytest.mark.parametrize("command", [
    ["sim2sim", "--policy", "pursuit", "--episodes", "1"],
    ["demo", "--episodes", "1"],
])
def test_an_unwritable_out_folder_is_refused_before_the_work(capsys, tmp_path, monkeypatch, command):
    def never(*args, **kwargs):
        raise AssertionError("the simulation ran before the output was checked")

    monkeypatch.setattr("mamtp_mj.evaluation.sim2sim.compare", never)
    a_file = tmp_path / "taken"
    a_file.write_text("")
    assert main([*command, "--out", str(a_file)]) == 2
    err = capsys.readouterr().err.strip()
    assert "is a file, not a folder" in err and "\n" not in err


def test_render_refuses_an_unwritable_file_before_flying(capsys, tmp_path, monkeypatch):
    monkeypatch.setattr("mamtp_mj.evaluation.render.record_and_render_3d",
                        lambda *a, **k: (_ for _ in ()).throw(AssertionError("flew")))
    blocker = tmp_path / "file"
    blocker.write_text("")
    assert main(["render", "--policy", "pursuit", "--out", str(blocker / "ep.mp4")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_sim2sim_writes_under_runs_by_default_not_into_the_checkout():
    from mamtp.cli import build_parser

    args = build_parser().parse_args(["sim2sim"])
    assert args.out == "runs/sim2sim"


@pytest.mark.mujoco
def test_eval_json_says_what_was_run(capsys):
    from mamtp_mj.task import TaskConfig

    assert main(["eval", "--policy", "pursuit", "--episodes", "2", "--seed", "4", "--json",
                 "--set", "relative_speed=0.9"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"] == json.loads(json.dumps(TaskConfig(relative_speed=0.9).to_dict()))
    assert out["seed"] == 4 and out["sim"] == "2d" and out["sensors"] is None
    assert out["policy"] == "scripted pure pursuit" and out["checkpoint"] is None
    assert main(["eval", "--episodes", "2", "--sim", "3d", "--sensors", "ideal", "--set",
                 "max_steps=3"]) == 0
    header = capsys.readouterr().out.splitlines()[0]
    assert "shipped policy" in header and "ideal sensors" in header


def test_every_flag_has_help_with_its_default():
    from mamtp.cli import build_parser

    parser = build_parser()
    for name, sub in parser._subparsers._group_actions[0].choices.items():
        for action in sub._actions:
            assert action.help, f"mamtp {name} {action.option_strings or action.dest}: no help"
        text = " ".join(sub.format_help().split())
        for action in sub._actions:
            shown = action.default not in (None, False, [], argparse.SUPPRESS)
            if shown and action.option_strings:
                assert f"(default: {action.default})" in text, f"mamtp {name} {action.dest}"
    assert "top floor" not in parser.format_help()


def test_train_takes_task_and_set(monkeypatch, tmp_path):
    seen = {}

    def fake_train(config, **kwargs):  # noqa: ARG001
        seen.update(kwargs, config=config)
        return {"episodes": 0}

    monkeypatch.setattr("mamtp.training.run.train", fake_train)
    assert main(["train", "configs/train/3v3_matd3.toml", "--out", str(tmp_path / "run"),
                 "--set", "relative_speed=0.8", "--set", "n_evaders=2"]) == 0
    assert seen["task_overrides"] == {"relative_speed": 0.8, "n_evaders": 2}
    assert main(["train", "configs/train/3v3_matd3.toml", "--out", str(tmp_path / "run2"),
                 "--task", "6v6_repulsive_v0.8_policy3"]) == 0
    assert seen["task_overrides"]["n_pursuers"] == 6 and seen["task_overrides"]["relative_speed"] == 0.8


def test_checkpoint_names_pick_the_shipped_policies_and_dot_slash_a_local_folder():
    from pathlib import Path

    from mamtp.training.evaluate import SHIPPED_POLICIES, checkpoint_path

    assert checkpoint_path(None) == checkpoint_path("default") == SHIPPED_POLICIES["default"]
    assert checkpoint_path("fast") == SHIPPED_POLICIES["fast"] and SHIPPED_POLICIES["fast"].is_file()
    assert checkpoint_path("./fast") == Path("fast")  # a local folder of that name
    assert checkpoint_path("runs/x/policy.pt") == Path("runs/x/policy.pt")
    assert SHIPPED_POLICIES["fast"].stat().st_size < 200_000  # ships in kilobytes


def test_eval_checkpoint_fast_runs_the_fast_evader_policy_on_its_own_task(capsys):
    assert main(["eval", "--checkpoint", "fast", "--episodes", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["task"]["relative_speed"] == 1.2 and out["task"]["allocation"] == "focus"
    assert out["policy"] == "shipped policy 'fast'" and out["checkpoint"] == "fast"


@pytest.mark.mujoco
def test_eval_and_render_checkpoint_fast_fly_in_mujoco(capsys, tmp_path):
    assert main(["eval", "--checkpoint", "fast", "--sim", "3d", "--episodes", "1",
                 "--set", "max_steps=3"]) == 0
    assert "shipped policy 'fast'" in capsys.readouterr().out.splitlines()[0]
    out = tmp_path / "fast.mp4"
    assert main(["render", "--checkpoint", "fast", "--sim", "2d", "--out", str(out),
                 "--set", "max_steps=5"]) == 0
    assert out.stat().st_size > 0


def _fake_train(monkeypatch):
    """``mamtp.training.run.train`` replaced by a recorder of its arguments."""
    seen = {}

    def fake_train(config, **kwargs):
        seen.update(kwargs, config=config)
        return {"episodes": 0}

    monkeypatch.setattr("mamtp.training.run.train", fake_train)
    return seen


def test_train_takes_train_field_overrides_like_the_sweep(monkeypatch, tmp_path):
    from mamtp.training.config import load_config

    seen = _fake_train(monkeypatch)
    config = "configs/train/3v3_matd3.toml"
    assert main(["train", config, "--out", str(tmp_path / "run"), "--set", "train.gamma=0.9",
                 "--set", "relative_speed=0.8", "--set", "task.n_evaders=2",
                 "--set", "train.hidden=[16, 16]"]) == 0
    assert seen["task_overrides"] == {"relative_speed": 0.8, "n_evaders": 2}
    _, cfg = load_config(seen["config"])
    _, base = load_config(config)
    assert cfg == base.replace(gamma=0.9, hidden=(16, 16))
    assert main(["train", config, "--out", str(tmp_path / "run2"), "--set", "n_pursuers=4"]) == 0
    assert seen["config"] == config  # no train field: the file itself, as before


@pytest.mark.parametrize(("item", "needle"), [
    ("train.gama=0.9", "--set 'train.gama=0.9': unknown train key 'gama'"),
    ("sweep.name=x", "--set 'sweep.name=x' is not allowed: must be FIELD=VALUE or task.FIELD"),
    ("train.gamma", "--set 'train.gamma' is not allowed"),
    ("task.speed=1", "unknown task key 'speed'"),
    ("train.batch_size=0", "batch_size"),
])
def test_train_refuses_a_bad_override_in_one_line_and_creates_nothing(capsys, monkeypatch, tmp_path,
                                                                       item, needle):
    seen = _fake_train(monkeypatch)
    out = tmp_path / "new" / "run"
    assert main(["train", "configs/train/3v3_matd3.toml", "--out", str(out), "--set", item]) == 2
    err = capsys.readouterr().err.strip()
    assert needle in err and "\n" not in err and not seen
    assert not (tmp_path / "new").exists()


@pytest.mark.parametrize(("path", "tables"), [
    ("configs/train/3v3_matd3.toml", "'train'"),
    ("configs/experiments/fig7.toml", "'sweep'"),
])
def test_eval_task_refuses_a_training_or_sweep_file(capsys, path, tables):
    assert main(["eval", "--policy", "pursuit", "--episodes", "1", "--task", path]) == 2
    err = capsys.readouterr().err.strip()
    assert f"'{path}' is not a task file: it has {tables}" in err and "\n" not in err


def test_a_task_file_in_a_task_table_alone_is_still_a_task_file(capsys, tmp_path):
    path = tmp_path / "t.toml"
    path.write_text("[task]\nn_pursuers = 2\nn_evaders = 2\n")
    assert main(["eval", "--policy", "pursuit", "--episodes", "1", "--task", str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["task"]["n_pursuers"] == 2
    path.write_text("n_pursuers = 2\n[train]\ngamma = 0.9\n")
    assert main(["eval", "--policy", "pursuit", "--episodes", "1", "--task", str(path)]) == 2
    assert "it has 'train' beside the task's keys" in capsys.readouterr().err


@pytest.mark.parametrize("command", [
    ["train", "/nonexistent.toml"],
    ["train", "configs/train/3v3_matd3.toml", "--task", "nope"],
    ["sim2sim", "--checkpoint", "/nope.pt"],
    ["sim2sim", "--policy", "pursuit", "--set", "relative_speed=-1"],
    ["demo", "--episodes", "1", "--seed", "-1"],
    ["experiment", "fig7", "--plot-only"],
    ["sweep", "configs/experiments/fig7.toml", "--set", "train.nope=1"],
])
def test_a_refused_command_creates_no_folder(capsys, tmp_path, command):
    out = tmp_path / "a" / "b"
    assert main([*command, "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mamtp") and "\n" not in err
    assert list(tmp_path.iterdir()) == [], err


def test_a_refused_render_creates_no_folder(capsys, tmp_path):
    out = tmp_path / "a" / "ep.mp4"
    assert main(["render", "--checkpoint", "/nope.pt", "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_a_refused_command_keeps_a_folder_that_was_there(capsys, tmp_path):
    (tmp_path / "kept").mkdir()
    assert main(["sim2sim", "--checkpoint", "/nope.pt", "--out", str(tmp_path / "kept")]) == 2
    assert (tmp_path / "kept").is_dir()


@pytest.mark.parametrize("command", [
    ["eval", "--policy", "pursuit", "--episodes", "1", "--sensors", "degraded"],
    ["eval", "--policy", "pursuit", "--episodes", "1", "--sim", "2d", "--sensors", "ideal"],
    ["render", "--policy", "pursuit", "--sim", "2d", "--sensors", "rtk", "--out", "OUT"],
])
def test_sensors_with_the_2d_model_are_refused_in_one_line(capsys, tmp_path, command):
    out = tmp_path / "v" / "ep.mp4"
    code = main([str(out) if a == "OUT" else a for a in command])
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert code == 2 and "is for --sim 3d: the 2D model has no sensors" in err and "\n" not in err
    assert captured.out == "" and not out.parent.exists()


def test_without_sensors_eval_2d_runs_and_3d_takes_rtk(monkeypatch, capsys):
    seen = []

    def report(task, policy, sim, sensors, **kwargs):  # noqa: ARG001
        seen.append((sim, sensors))
        return {"policy": "p", "checkpoint": None, "sim": sim, "seed": 0, "task": {},
                "sensors": sensors if sim == "3d" else None}

    monkeypatch.setattr("mamtp_mj.evaluation.report.evaluation_report", report)
    for sim in ("2d", "3d"):
        assert main(["eval", "--policy", "pursuit", "--sim", sim, "--json"]) == 0
    assert main(["eval", "--policy", "pursuit", "--sim", "3d", "--sensors", "ideal", "--json"]) == 0
    assert seen == [("2d", "rtk"), ("3d", "rtk"), ("3d", "ideal")]


def test_every_benchmark_names_a_function_that_exists_and_gets_quick(monkeypatch):
    import importlib

    from mamtp.cli import BENCHMARKS, CliError, run_benchmark

    assert list(BENCHMARKS) == ["env2d", "train", "mujoco", "controller", "sweep", "safety"]
    for name, (module, function, _) in BENCHMARKS.items():
        assert callable(getattr(importlib.import_module(module), function)), name
        monkeypatch.setattr(f"{module}.{function}", lambda name=name, **kw: {"name": name, **kw})
    assert run_benchmark("env2d", quick=True) == {"name": "env2d", "quick": True}
    assert run_benchmark("mujoco", quick=True) == {"name": "mujoco", "seconds": 1.0}
    assert run_benchmark("sweep") == {"name": "sweep", "quick": False}
    with pytest.raises(CliError, match="unknown benchmark 'gpu'; expected one of env2d, train"):
        run_benchmark("gpu")
