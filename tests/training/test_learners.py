"""mamtp.training.learners: every learner implements the one interface, the registry and the Learner
enum match, run folders are told finished and listed by their files, a policy file or run folder
is told apart by its format, MATD3's runs train alone or side by side as the sweep did, and PPO
(the optional extra ``sb3``) is importable without it and refuses in one line when used."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.training import checkpoint, ppo
from mamtp.training.learners import (
    FORMAT_ORDER,
    LEARNERS,
    Learner,
    LearnerEntry,
    LearnerError,
    MATD3Learner,
    PPOLearner,
    Run,
    learner,
    learner_of,
    missing_for,
)

from mamtp_mj.task import TaskConfig

ROOT = Path(__file__).resolve().parents[2]
INTERFACE = ("train", "complete", "recognizes", "trained_task", "load_policy")
BLOCK_SB3 = ("import sys; sys.modules['stable_baselines3'] = None; "
             "sys.modules['supersuit'] = None; ")  # as if the extra were not installed
needs_sb3 = pytest.mark.skipif(ppo.sb3_missing() is not None, reason="needs the extra sb3")


def sb3_like_zip(path: Path) -> Path:
    """A zip laid out as SB3 saves a model (first member ``data``), without SB3."""
    with zipfile.ZipFile(path, "w") as zf:
        zf.writestr("data", "{}")
        zf.writestr("_stable_baselines3_version", "2")
    return path


# ---- the registry ----
def test_every_learner_has_one_entry_and_every_entry_is_a_learner():
    assert set(LEARNERS) == set(Learner)
    assert set(FORMAT_ORDER) == set(Learner) and len(FORMAT_ORDER) == len(Learner)
    for name, entry in LEARNERS.items():
        assert entry.name is name and learner(name.value) is entry


@pytest.mark.parametrize("name", list(Learner))
def test_every_learner_implements_the_interface(name):
    entry = LEARNERS[name]
    assert LearnerEntry.__abstractmethods__ == set(INTERFACE)
    for method in INTERFACE:
        assert getattr(type(entry), method) is not getattr(LearnerEntry, method), method
    assert entry.table in ("train", "ppo")
    assert next(iter(entry.policies)) == "final" and set(entry.policies) <= {"final", "best"}
    assert {*entry.policies.values(), "run.json"} <= set(entry.run_files)


@pytest.mark.parametrize("name", ["sac", "MATD3", "", 3, ["ppo"], None])
def test_an_unknown_learner_is_one_line_naming_it(name):
    with pytest.raises(LearnerError) as exc:
        learner(name)
    message = str(exc.value)
    assert repr(name) in message and "one of matd3, ppo" in message and "\n" not in message


def test_missing_for_names_the_extra_only_for_learners_that_lack_it(monkeypatch):
    assert missing_for([]) is None and missing_for(["matd3", "matd3"]) is None
    monkeypatch.setitem(sys.modules, "stable_baselines3", None)  # as if not installed
    assert missing_for(["matd3"]) is None
    assert "pip install -e .[sb3]" in missing_for(["matd3", "ppo"])
    with pytest.raises(LearnerError):
        missing_for(["sac"])


# ---- finished runs and their policy files ----
@settings(max_examples=25, deadline=None)
@given(recorded=st.one_of(st.none(), st.integers(0, 6)), target=st.integers(1, 6),
       final=st.booleans(), best=st.booleans())
def test_a_matd3_run_is_finished_at_its_episodes_with_its_final_policy(
        tmp_path_factory, recorded, target, final, best):
    run = tmp_path_factory.mktemp("run")
    if recorded is not None:
        (run / "run.json").write_text(json.dumps({"episodes": recorded, "wall_s": 1.0}))
    for name, present in (("policy.pt", final), ("policy_best.pt", best)):
        if present:
            (run / name).write_bytes(b"x")
    entry = LEARNERS[Learner.MATD3]
    done = entry.finished(run, {"episodes": target})
    assert (done is not None) == (recorded == target and final)
    if done is not None:
        assert done == {"episodes": recorded, "wall_s": 1.0}
    files = entry.policy_files(run)
    assert list(files) == [r for r, present in (("final", final), ("best", best)) if present]
    assert all(path.parent == run and path.is_file() for path in files.values())


@settings(max_examples=25, deadline=None)
@given(recorded=st.one_of(st.none(), st.integers(0, 500)), target=st.integers(1, 500),
       model=st.booleans())
def test_a_ppo_run_is_finished_at_its_timesteps_with_its_model(tmp_path_factory, recorded, target,
                                                                 model):
    run = tmp_path_factory.mktemp("run")
    (run / "run.json").write_text(json.dumps({"learner": "ppo", "timesteps": recorded}))
    if model:
        sb3_like_zip(run / "ppo_shared.zip")
    entry = LEARNERS[Learner.PPO]
    done = entry.finished(run, {"timesteps": target})
    assert (done is not None) == ((recorded or 0) >= target and model)
    assert entry.policy_files(run) == ({"final": run / "ppo_shared.zip"} if model else {})
    assert entry.snapshots(run) == []


def test_no_run_json_is_not_finished(tmp_path):
    (tmp_path / "policy.pt").write_bytes(b"x")
    assert LEARNERS[Learner.MATD3].finished(tmp_path, {"episodes": 1}) is None
    assert LEARNERS[Learner.PPO].finished(tmp_path / "nothing", {"timesteps": 1}) is None


def test_matd3_snapshots_are_the_runs_saved_policies_in_order(tmp_path):
    (tmp_path / "snapshots").mkdir()
    for episode in (20, 5, 100):
        (tmp_path / "snapshots" / f"policy_ep{episode:06d}.pt").write_bytes(b"x")
    got = LEARNERS[Learner.MATD3].snapshots(tmp_path)
    assert [e for e, _ in got] == [5, 20, 100]
    assert got[0][1] == tmp_path / "snapshots" / "policy_ep000005.pt"


# ---- telling formats apart ----
def test_an_sb3_model_is_told_from_a_torch_file_without_sb3(tmp_path):
    assert checkpoint.is_sb3_model(sb3_like_zip(tmp_path / "m.zip"))
    torch.save({"a": 1}, tmp_path / "t.pt")
    assert not checkpoint.is_sb3_model(tmp_path / "t.pt")
    with zipfile.ZipFile(tmp_path / "other.zip", "w") as zf:
        zf.writestr("x/data.pkl", "{}")
    assert not checkpoint.is_sb3_model(tmp_path / "other.zip")
    (tmp_path / "text").write_text("data" * 20)
    (tmp_path / "short").write_bytes(b"PK\x03\x04")
    for name in ("text", "short", "absent", ""):
        assert not checkpoint.is_sb3_model(tmp_path / name)
    head = (tmp_path / "m.zip").read_bytes()[:40]  # a truncated model is still one
    (tmp_path / "cut.zip").write_bytes(head)
    assert checkpoint.is_sb3_model(tmp_path / "cut.zip")


def test_learner_of_tells_a_ppo_run_from_a_matd3_one(tmp_path):
    ppo_run, matd3_run, both = tmp_path / "ppo", tmp_path / "matd3", tmp_path / "both"
    for run in (ppo_run, matd3_run, both):
        run.mkdir()
    sb3_like_zip(ppo_run / "ppo_shared.zip")
    (matd3_run / "checkpoint.pt").write_bytes(b"x")
    sb3_like_zip(both / "ppo_shared.zip")
    (both / "policy.pt").write_bytes(b"x")
    torch.save({"a": 1}, tmp_path / "t.pt")
    (tmp_path / "random").write_bytes(b"\x00" * 10)
    assert isinstance(learner_of(ppo_run), PPOLearner)
    assert isinstance(learner_of(ppo_run / "ppo_shared.zip"), PPOLearner)
    for path in (matd3_run, both, tmp_path / "t.pt", tmp_path / "random", tmp_path / "absent"):
        assert isinstance(learner_of(path), MATD3Learner), path


def test_the_matd3_loader_names_an_sb3_model_for_what_it_is(tmp_path):
    from mamtp.training.checkpoint import CheckpointError, load_checked

    with pytest.raises(CheckpointError, match="an SB3 model"):
        load_checked(sb3_like_zip(tmp_path / "ppo_shared.zip"))


def test_the_matd3_entry_loads_as_the_evaluator_does():
    from mamtp.training.evaluate import checkpoint_info, load_policy, shipped_policy_path

    path = shipped_policy_path()
    entry = learner_of(path)
    assert isinstance(entry, MATD3Learner)
    assert entry.trained_task(path) == checkpoint_info(path)["task"]
    task = TaskConfig(observe_rates=True)  # the shipped policy's
    obs = np.random.default_rng(0).normal(size=(5, 3, task.obs_dim))
    np.testing.assert_array_equal(entry.load_policy(path, task)(obs), load_policy(path, task)(obs))


# ---- MATD3's runs: alone or side by side, as the sweep trained them ----
@pytest.fixture
def calls(monkeypatch):
    """Stand-ins for the trainer that record how they were called."""
    from mamtp.training.run import RunError

    log: list[tuple] = []

    def alone(config, out_dir=None, seed=0, resume=None, progress=True, tensorboard=False):
        resumed = resume is not None
        assert resumed == (config is None)  # a resume reads its folder's own config and seed
        log.append(("alone", resumed, Path(resume or out_dir).name, None if resumed else seed,
                    tensorboard))
        return {"episodes": 4}

    def together(config, out_dirs, seeds=None, progress=False, tensorboard=False, resume=False):
        if resume and log and log[-1] == ("refuse",):
            raise RunError("checkpoints at different episodes")
        log.append(("together", resume, [Path(d).name for d in out_dirs], seeds))
        return [{"episodes": 4}] * len(out_dirs)

    monkeypatch.setattr("mamtp.training.run.train", alone)
    monkeypatch.setattr("mamtp.training.side_by_side.train_side_by_side", together)
    return log


def _runs(tmp_path, started):
    runs = []
    for k, s in enumerate(started):
        run = tmp_path / f"seed{k}"
        run.mkdir()
        if s:
            (run / "checkpoint.pt").write_bytes(b"x")
            (run / "config.toml").write_text("")
        runs.append(Run(k, run))
    return runs


TASK = TaskConfig().to_dict()
TRAIN = {"episodes": 4}


@pytest.mark.parametrize("started, side_by_side, expected", [
    ((False,), True, [("alone", False, "seed0", 0, True)]),
    ((True,), True, [("alone", True, "seed0", None, True)]),
    ((False, False), True, [("together", False, ["seed0", "seed1"], [0, 1])]),
    ((True, True), True, [("together", True, ["seed0", "seed1"], None)]),
    ((False, False), False, [("alone", False, "seed0", 0, True), ("alone", False, "seed1", 1, True)]),
    ((True, False), True, [("alone", True, "seed0", None, True), ("alone", False, "seed1", 1, True)]),
])
def test_matd3_trains_alone_or_side_by_side(tmp_path, calls, started, side_by_side, expected):
    runs = _runs(tmp_path, started)
    out = LEARNERS[Learner.MATD3].train(TASK, TRAIN, runs, side_by_side=side_by_side,
                                        tensorboard=True)
    assert out == [{"episodes": 4}] * len(runs) and calls == expected
    for run, s in zip(runs, started, strict=True):  # a fresh start empties its folder
        assert (run.run_dir / "checkpoint.pt").is_file() == s


def test_matd3_checkpoints_at_different_episodes_resume_each_alone(tmp_path, calls):
    calls.append(("refuse",))
    LEARNERS[Learner.MATD3].train(TASK, TRAIN, _runs(tmp_path, (True, True)), tensorboard=True)
    assert calls[1:] == [("alone", True, "seed0", None, True), ("alone", True, "seed1", None, True)]


# ---- PPO without the extra ----
@pytest.mark.slow
def test_importing_the_learners_needs_no_sb3_and_using_ppo_is_one_line(tmp_path):
    model = sb3_like_zip(tmp_path / "ppo_shared.zip")
    code = BLOCK_SB3 + f"""
from pathlib import Path
from mamtp_mj.task import TaskConfig
from mamtp.training.learners import LEARNERS, Learner, Run
from mamtp.training import checkpoint, ppo
entry = LEARNERS[Learner.PPO]
print(entry.missing())
for use in (lambda: entry.train(TaskConfig().to_dict(), {{}}, [Run(0, Path({str(tmp_path)!r}) / "r")]),
            lambda: entry.load_policy({str(model)!r}, TaskConfig())):
    try:
        use()
    except ppo.SB3Missing as exc:
        print(exc)
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.strip().splitlines()
    assert len(lines) == 3 and all("pip install -e .[sb3]" in line for line in lines)
    assert lines[2].startswith(f"{str(model)!r} is an SB3 model")
    assert not (tmp_path / "r").exists()  # nothing written on refusal


def test_eval_of_an_sb3_model_without_the_extra_names_it(tmp_path, capsys, monkeypatch):
    from mamtp.cli import main

    monkeypatch.setitem(sys.modules, "stable_baselines3", None)
    run = tmp_path / "run"
    run.mkdir()
    sb3_like_zip(run / "ppo_shared.zip")
    for path in (run, run / "ppo_shared.zip"):
        assert main(["eval", "--checkpoint", str(path), "--episodes", "1"]) == 2
        err = capsys.readouterr().err.strip()
        assert "\n" not in err and "an SB3 model" in err and "pip install -e .[sb3]" in err
        assert "torch file" not in err


# ---- a tiny PPO run, evaluated as mamtp eval does ----
@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    if ppo.sb3_missing():
        pytest.skip("needs the extra sb3")
    run = tmp_path_factory.mktemp("ppo") / "seed3"
    task = TaskConfig(n_pursuers=2, n_evaders=2).to_dict()
    settings = {"timesteps": 32, "n_steps": 16, "batch_size": 16, "envs": 1}
    [summary] = LEARNERS[Learner.PPO].train(task, settings, [Run(3, run)])
    return run, summary, settings


@pytest.mark.slow
def test_a_ppo_run_is_finished_and_lists_its_model(ppo_run):
    run, summary, settings = ppo_run
    entry = learner_of(run)
    assert isinstance(entry, PPOLearner) and learner_of(run / "ppo_shared.zip") is entry
    assert summary["seed"] == 3 and summary["timesteps"] >= 32
    assert entry.finished(run, settings) == summary
    assert entry.finished(run, {**settings, "timesteps": summary["timesteps"] + 1}) is None
    assert entry.policy_files(run) == {"final": run / "ppo_shared.zip"}
    assert entry.trained_task(run)["n_pursuers"] == 2


@pytest.mark.slow
def test_eval_checkpoint_loads_a_ppo_run_on_its_own_task(ppo_run, capsys):
    from mamtp.cli import main
    from mamtp_mj.evaluation.episodes import evaluate_2d

    run, _, _ = ppo_run
    printed = []
    for path in (run, run / "ppo_shared.zip"):
        assert main(["eval", "--checkpoint", str(path), "--episodes", "3", "--seed", "2",
                     "--json"]) == 0
        printed.append(json.loads(capsys.readouterr().out))
    task = TaskConfig(n_pursuers=2, n_evaders=2)
    direct = evaluate_2d(task, ppo.load_ppo_policy(run, task), 3, seed=2)
    for result in printed:
        assert result["task"]["n_pursuers"] == 2 and result["episodes"] == 3
        for key in ("success_rate", "collision_rate", "timeout_rate", "mean_captures"):
            assert result[key] == direct[key], key


@pytest.mark.slow
def test_eval_of_a_ppo_run_on_a_task_it_does_not_fit_is_one_line(ppo_run, capsys):
    from mamtp.cli import main

    run, _, _ = ppo_run
    assert main(["eval", "--checkpoint", str(run), "--set", "n_pursuers=4", "--set",
                 "n_evaders=4", "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "SB3 model" in err and "observes" in err
    assert main(["eval", "--checkpoint", str(run), "--set", "observe_rates=true",
                 "--episodes", "1"]) == 2
    assert "observe_rates" in capsys.readouterr().err


@pytest.mark.slow
def test_a_damaged_sb3_model_is_named_for_what_it_is(ppo_run, tmp_path, capsys):
    from mamtp.cli import main

    data = (ppo_run[0] / "ppo_shared.zip").read_bytes()
    cut = tmp_path / "ppo_shared.zip"
    cut.write_bytes(data[: len(data) // 2])
    assert main(["eval", "--checkpoint", str(cut), "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "an SB3 model" in err and "truncated or damaged" in err
    assert "torch file" not in err
