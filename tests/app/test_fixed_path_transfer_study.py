"""The fixed-path transfer study (``python -m mamtp.studies.fixed_path_transfer``): each
committed repulsive-trained checkpoint on every evader path, its own task otherwise; the two
files; one-line refusals of bad input."""

from __future__ import annotations

import json

import pytest
from mamtp.training.evaluate import checkpoint_info, load_policy

from mamtp.cli import resolve_policy
from mamtp.experiments.stats import sample_std as seed_std
from mamtp.experiments.stats import wilson
from mamtp.studies import fixed_path_transfer as fpt
from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.task import task_from_dict


def test_every_group_names_committed_checkpoints_of_repulsive_training():
    for group, (_, checkpoints) in fpt.GROUPS.items():
        assert checkpoints, group
        for ck in checkpoints.values():
            path = fpt.REPO / ck
            assert path.is_file(), ck
            _, task, _ = resolve_policy(None, str(path), None, [])
            assert task.evader_path == "repulsive" and task.n_pursuers == 3, ck
    assert set(fpt.GROUPS["policy3-dao-v1.0"][1]) == {0, 1, 2}


@pytest.mark.slow
def test_the_study_evaluates_each_checkpoint_on_its_task_with_the_path_changed(tmp_path):
    out = tmp_path / "fpt"
    args = ["--episodes", "3", "--groups", "policy3-v0.8", "--points-3d", "", "--set",
            "max_steps=40", "--out", str(out)]
    assert fpt.main(args) == 0
    data = json.loads((out / "transfer.json").read_text())
    learned = [r for r in data["rows"] if r["policy"] == "learned"]
    assert [(r["seed"], r["path"]) for r in learned] == [
        (s, p) for p in fpt.PATHS for s in (0, 1, 2)]
    row = next(r for r in learned if r["seed"] == 1 and r["path"] == "concentric")
    ck = fpt.REPO / fpt.GROUPS["policy3-v0.8"][1][1]
    task = task_from_dict({**checkpoint_info(ck)["task"], "evader_path": "concentric",
                           "max_steps": 40})
    expect = evaluate_2d(task, load_policy(ck, task), 3, seed=0)  # the same evaluation
    assert row["success_rate"] == expect["success_rate"] and row["episodes"] == 3
    assert row["mean_steps_success"] == expect["mean_steps_success"]
    assert row["success_wilson"] == list(wilson(expect["success_rate"] * 3, 3))
    group = next(g for g in data["summary"] if g["path"] == "concentric" and g["policy"] == "learned")
    assert group["success_std"] == seed_std([r["success_rate"] for r in learned
                                             if r["path"] == "concentric"])
    md = (out / "transfer.md").read_text()
    assert "policy3-v0.8" in md and "| concentric |" in md and "max_steps=40" in md
    assert sorted(p.name for p in out.iterdir()) == ["transfer.json", "transfer.md"]


@pytest.mark.parametrize(("args", "needle"), [
    (["--groups", "nonsense"], "expected some of"),
    (["--points-3d", "shipped:0:circle"], "is not GROUP:SEED:PATH"),
    (["--points-3d", "policy3-v0.8:1:spiral", "--groups", "policy3-v0.8"], "is not GROUP:SEED:PATH"),
    (["--set", "evader_path=circle"], "the study sets it"),
    (["--set", "n_pursuers=0", "--groups", "shipped", "--points-3d", ""], "n_pursuers=0"),
    (["--episodes", "0"], "need counts >= 1"),
])
def test_bad_input_is_refused_before_any_episode(args, needle, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        fpt.main([*args, "--out", str(tmp_path / "never")])
    assert exc.value.code == 2 and needle in capsys.readouterr().err
    assert not (tmp_path / "never").exists()  # nothing written on refusal
