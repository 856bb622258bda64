"""examples/sb3_ppo.py: PPO shared by the pursuers through SuperSuit and Stable-Baselines3 trains,
bootstraps timeouts as truncations, and ends with the project's evaluation summary; without the
extra ``sb3`` it prints the install hint in one line."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mamtp.training.ppo import sb3_missing

from mamtp_mj.task import TaskConfig

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "sb3_ppo.py"
needs_sb3 = pytest.mark.skipif(sb3_missing() is not None, reason="needs the extra sb3")


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("sb3_ppo_example", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@needs_sb3
@pytest.mark.slow
def test_a_few_hundred_steps_train_save_and_print_the_summary(example, tmp_path, capsys):
    summary = example.main(["--timesteps", "300", "--envs", "2", "--n-steps", "32", "--batch-size", "64",
                            "--eval-episodes", "4", "--seed", "1", "--out", str(tmp_path)])
    for key in ("episodes", "success_rate", "mean_steps_success", "collision_rate", "timeout_rate",
                "mean_captures", "timesteps", "train_wall_s", "gamma"):
        assert key in summary
    assert summary["episodes"] == 4 and summary["timesteps"] >= 300
    assert summary["gamma"] == 0.99  # SB3's default
    assert 0.0 <= summary["success_rate"] <= 1.0
    assert (tmp_path / "ppo_shared.zip").is_file()
    assert json.loads((tmp_path / "summary.json").read_text())["episodes"] == 4
    printed = capsys.readouterr().out
    assert json.loads(printed)["success_rate"] == summary["success_rate"]


@pytest.mark.parametrize("gamma", ["1.0", "-0.1"])
def test_a_discount_outside_0_1_is_refused_in_one_line(example, gamma, capsys):
    with pytest.raises(SystemExit):
        example.parse_args(["--gamma", gamma])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert f"--gamma {float(gamma)}" in err and "[0, 1)" in err


def test_the_default_task_is_the_papers(example):
    task = example.make_task()
    assert (task.n_pursuers, task.n_evaders, task.relative_speed) == (3, 3, 1.0)
    assert task.evader_path == "repulsive" and not task.observe_rates
    assert example.make_task(relative_speed=0.8).relative_speed == 0.8


@needs_sb3
def test_timeouts_reach_sb3_as_truncations_with_the_final_observation(example):
    vec = example.make_vec_env(TaskConfig(max_steps=4), envs=2)
    assert vec.num_envs == 6 and vec.get_attr("render_mode") == [None] * 6
    vec.seed(3)
    first = vec.reset()
    for _ in range(4):
        obs, _, done, infos = vec.step(np.zeros((6, 1), dtype=np.float32))
    assert done.all()
    for info in infos:
        assert info["outcome"] == "timeout" and info["TimeLimit.truncated"] is True
        assert info["terminal_observation"].shape == (12,)
    assert not np.array_equal(obs, np.stack([i["terminal_observation"] for i in infos]))  # reset
    vec.seed(3)
    np.testing.assert_array_equal(vec.reset(), first)  # seed() then reset(): the same episodes
    per_copy = first.reshape(2, 3, -1)
    assert not np.array_equal(per_copy[0], per_copy[1])  # copy k is reset with seed + k


@needs_sb3
def test_a_termination_is_not_a_truncation(example):
    vec = example.make_vec_env(TaskConfig(capture_radius=4.9), envs=1)  # every evader caught at once
    vec.seed(0)
    vec.reset()
    _, _, done, infos = vec.step(np.zeros((3, 1), dtype=np.float32))
    assert done.all()
    for info in infos:
        assert info["outcome"] == "success" and info["TimeLimit.truncated"] is False


@needs_sb3
@pytest.mark.slow
def test_wall_s_ends_training_at_the_wall_time_not_the_timesteps(example, capsys):
    summary = example.main(["--timesteps", "100000000", "--wall-s", "3", "--envs", "1",
                            "--n-steps", "32", "--batch-size", "32", "--eval-episodes", "1"])
    assert 0 < summary["timesteps"] < 100_000_000
    assert 3.0 <= summary["train_wall_s"] < 60.0 and summary["wall_limit_s"] == 3.0
    capsys.readouterr()


@pytest.mark.parametrize("value", ["0", "-5"])
def test_a_wall_time_that_is_not_positive_is_refused_in_one_line(example, capsys, value):
    with pytest.raises(SystemExit) as exc:
        example.parse_args(["--wall-s", value])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--wall-s" in err and "positive" in err


@pytest.mark.slow
@pytest.mark.parametrize("blocked", [("supersuit",),
                                     ("stable_baselines3", "supersuit")])
def test_without_the_extra_the_example_prints_the_install_hint_in_one_line(tmp_path, blocked):
    out = tmp_path / "out"
    block = "".join(f"sys.modules[{name!r}] = None; " for name in blocked)  # as if not installed
    code = (f"import runpy, sys; {block}sys.argv = ['sb3_ppo.py', '--out', {str(out)!r}]; "
            f"runpy.run_path({str(EXAMPLE)!r}, run_name='__main__')")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    assert done.returncode == 2 and done.stdout == ""
    err = done.stderr.strip()
    assert "\n" not in err and "Traceback" not in err
    assert err.startswith("sb3_ppo.py: error: the PPO learner needs ")
    assert err.endswith("pip install -e .[sb3]") and all(name in err for name in blocked)
    assert not out.exists()  # nothing written on refusal
