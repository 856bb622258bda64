"""The results study (``python -m mamtp.studies.results OUT.md RUN...``): scripted baselines on
each run's own task, groups by (task, algorithm), the output place checked before evaluating."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from mamtp.training.config import TrainConfig
from mamtp.training.run import train

from mamtp.studies import results
from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.evaluation.scripted import proportional_navigation_policy, pure_pursuit_policy
from mamtp_mj.task import TaskConfig

TASK_A = TaskConfig(max_steps=20)  # 3v3, short episodes
TASK_B = TaskConfig(n_pursuers=2, n_evaders=2, max_steps=20)
TINY = TrainConfig(episodes=4, batch_size=32, replay_size=300, hidden=(8,), num_envs=4,
                   warmup_steps=64, updates_per_step=0.25, dao_epsilon=4, eval_every=4,
                   eval_episodes=2, checkpoint_every=4)
SEED = 7


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("study")
    out = {"a_dao": root / "a_dao", "a_matd3": root / "a_matd3", "b_dao": root / "b_dao"}
    train((TASK_A, TINY), out["a_dao"], seed=0, progress=False)
    train((TASK_A, TINY.replace(algo="matd3")), out["a_matd3"], seed=0, progress=False)
    train((TASK_B, TINY), out["b_dao"], seed=0, progress=False)
    out["a_dao_2"] = root / "a_dao_2"  # a second run of the same task and algorithm
    shutil.copytree(out["a_dao"], out["a_dao_2"])
    return out


def _record(monkeypatch: pytest.MonkeyPatch) -> list[tuple[TaskConfig, int, int]]:
    calls: list[tuple[TaskConfig, int, int]] = []

    def recording(task, policy, episodes, seed=0, num_envs=64, progress=False):
        calls.append((task, episodes, seed))
        return evaluate_2d(task, policy, episodes, seed=seed, num_envs=num_envs)

    monkeypatch.setattr(results, "evaluate_2d", recording)
    return calls


@pytest.mark.slow
def test_scripted_baselines_fly_each_runs_own_task_once(runs, monkeypatch) -> None:
    calls = _record(monkeypatch)
    order = [runs["a_dao"], runs["b_dao"], runs["a_dao_2"], runs["a_matd3"]]
    rows = results.evaluate_runs(order, speeds=(0.9,), episodes=2, seed=SEED)
    # two distinct tasks, two scripted pursuers each, once; then the four runs
    assert len(calls) == 4 + 4 and len(rows) == 8
    assert all(seed == SEED and episodes == 2 for _, episodes, seed in calls)  # the runs' seeds
    scripted = [(r, c[0]) for r, c in zip(rows, calls, strict=True) if r["algo"].startswith("scripted")]
    a, b = TASK_A.replace(relative_speed=0.9), TASK_B.replace(relative_speed=0.9)
    assert [t for _, t in scripted] == [a, a.replace(observe_rates=True), b, b.replace(observe_rates=True)]
    assert [r["task"] for r, _ in scripted] == [results.task_label(TASK_A)] * 2 + \
        [results.task_label(TASK_B)] * 2
    # the runs fly their own tasks too, at the study's speed
    assert [c[0] for c in calls[4:]] == [a, b, a, a]
    # the numbers are those of the scripted pursuers on that task with those seeds
    direct = evaluate_2d(b, pure_pursuit_policy(b), 2, seed=SEED, num_envs=100)
    row = next(r for r, t in scripted if t == b)
    assert row["policy"] == "scripted pure pursuit" and row["success_rate"] == direct["success_rate"]
    assert row["per_pursuer_return"] == direct["per_pursuer_return"]
    b_rates = b.replace(observe_rates=True)
    direct = evaluate_2d(b_rates, proportional_navigation_policy(b_rates), 2, seed=SEED, num_envs=100)
    row = next(r for r, t in scripted if t == b_rates)
    assert row["per_pursuer_return"] == direct["per_pursuer_return"]


def test_without_runs_the_baselines_fly_the_default_task(monkeypatch) -> None:
    calls = _record(monkeypatch)
    results.evaluate_runs([], speeds=(1.0,), episodes=1, seed=SEED)
    assert [c[0] for c in calls] == [TaskConfig(), TaskConfig(observe_rates=True)]


@pytest.mark.slow
def test_runs_are_grouped_by_task_and_algorithm(runs) -> None:
    order = [runs["a_dao"], runs["b_dao"], runs["a_dao_2"], runs["a_matd3"]]
    rows = results.evaluate_runs(order, speeds=(1.0,), episodes=2, seed=SEED, scripted=False)
    agg = results.aggregate(rows)
    la, lb = results.task_label(TASK_A), results.task_label(TASK_B)
    assert la == "3v3 repulsive policy3, max_steps=20" and lb == "2v2 repulsive policy3, max_steps=20"
    groups = {(g["task"], g["algo"]): g["runs"] for g in agg}
    assert groups == {(la, "dao-matd3"): 2, (la, "matd3"): 1, (lb, "dao-matd3"): 1}
    a_dao = [r for r in rows if r["task"] == la and r["algo"] == "dao-matd3"]
    expected = sum(r["success_rate"] for r in a_dao) / 2
    assert next(g for g in agg if g["task"] == la and g["algo"] == "dao-matd3")["success_rate"] \
        == pytest.approx(expected)
    # several tasks: the policy and algo cells name the task; the columns stay
    text = results.to_markdown(rows, agg)
    assert f"| a_dao ({la}) | 1.0 |" in text and f"| dao-matd3 ({lb}) | 1.0 | 1 |" in text
    assert "| policy | speed | success | mean steps (successes) | collision | timeout | " \
           "per-pursuer return | spread |" in text
    assert "| algo | speed | runs | success (mean +- sd) | mean steps (mean +- sd) | " \
           "spread (mean +- sd) |" in text
    # one task: the table as before, no task in the cells
    one = [r for r in rows if r["task"] == la]
    text = results.to_markdown(one, results.aggregate(one))
    assert "| a_dao | 1.0 |" in text and "| dao-matd3 | 1.0 | 2 |" in text and "(3v3" not in text


@pytest.mark.slow
def test_an_unwritable_output_is_one_line_exit_2_before_any_evaluation(runs, tmp_path, monkeypatch,
                                                                      capsys) -> None:
    def no_evaluation(*args, **kwargs):
        raise AssertionError("evaluated before the output was checked")

    monkeypatch.setattr(results, "evaluate_2d", no_evaluation)
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    for out in (blocker / "out.md", tmp_path):  # under a file; a folder
        assert results.main([str(out), str(runs["a_dao"])]) == 2
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and str(out) in err
    assert results.main([str(tmp_path / "out.md"), str(tmp_path / "no_run")]) == 2  # a missing run
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "does not exist" in err
    assert not (tmp_path / "out.md").exists()


@pytest.mark.slow
def test_the_command_exits_2_with_one_line(tmp_path) -> None:
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    proc = subprocess.run([sys.executable, "-m", "mamtp.studies.results", str(blocker / "o.md"),
                           "training/shipped"], capture_output=True, text=True,
                          cwd=Path(__file__).resolve().parents[2], timeout=120)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and "o.md" in proc.stderr


def test_a_missing_output_folder_is_created(runs, tmp_path, monkeypatch, capsys) -> None:
    real = results.evaluate_runs
    monkeypatch.setattr(results, "evaluate_runs",
                        lambda r: real(r, speeds=(1.0,), episodes=2, seed=SEED))
    out = tmp_path / "new" / "deeper" / "table.md"
    assert results.main([str(out), str(runs["a_dao"])]) == 0
    assert out.is_file() and out.with_suffix(".json").is_file()
    assert "| a_dao | 1.0 |" in out.read_text() and out.read_text() in capsys.readouterr().out


def test_help_prints_the_usage_and_a_flag_is_refused_without_writing_a_file(tmp_path, monkeypatch,
                                                                           capsys) -> None:
    from mamtp.studies.results import main

    monkeypatch.chdir(tmp_path)
    assert main(["--help"]) == 0
    assert "usage: python -m mamtp.studies.results OUT.md RUN_DIR" in capsys.readouterr().out
    assert main(["out.md", "--episodes", "5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "'--episodes' is not allowed" in err and "\n" not in err
    assert list(tmp_path.iterdir()) == []  # neither --help nor out.md written
