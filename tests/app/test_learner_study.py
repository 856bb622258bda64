"""The learner study (``python -m mamtp.studies.learner``): the seeds' band by hand, and a
tiny study end to end (runs, summary keys, a rerun that trains nothing again)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from mamtp.studies import learner

HEADER = "episode,success_rate\n"


def _metrics(path: Path, rows: list[tuple[int, float]]) -> Path:
    path.mkdir(parents=True)
    (path / "metrics.csv").write_text(HEADER + "".join(f"{e},{s}\n" for e, s in rows))
    return path


def test_band_is_the_std_over_seeds_of_the_last_half(tmp_path: Path) -> None:
    eps = [250, 500, 750, 1000]
    a = _metrics(tmp_path / "a", list(zip(eps, [0.5, 1.0, 0.8, 0.9], strict=True)))
    b = _metrics(tmp_path / "b", list(zip(eps, [0.5, 0.6, 0.8, 0.7], strict=True)))
    out = learner.band([a, b])
    # last half: episodes >= 500; std over 2 seeds = |a - b| / 2 = 0.2, 0, 0.1
    assert out["late_evals"] == 3
    assert math.isclose(out["band_std_mean"], 0.1) and math.isclose(out["band_std_max"], 0.2)
    assert math.isclose(out["within_run_std_mean"], math.sqrt(0.02 / 3))


TOML = """[task]
n_pursuers = 2
n_evaders = 2
max_steps = 20
[train]
algo = "matd3"
episodes = 8
batch_size = 32
replay_size = 300
hidden = [8]
num_envs = 4
warmup_steps = 64
updates_per_step = 0.25
eval_every = 4
eval_episodes = 2
checkpoint_every = 4
"""


@pytest.mark.slow
def test_a_tiny_study_end_to_end_and_rerun(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TOML)
    out = tmp_path / "study"
    argv = [str(cfg), "--out", str(out), "--seeds", "3,4", "--eval-episodes", "6",
            "--set", "train.critic_grad_clip=5.0", "--leaders"]
    learner.main(argv)
    summary = json.loads((out / "summary.json").read_text())
    own = summary["per_seed"][0]["leaders"]["own"]  # MATD3: every pursuer its own actor too
    assert set(own) == {"report", "report_steps", "pick_100", "pick_100_steps", "pick_500",
                        "pick_500_steps"}
    assert [r["seed"] for r in summary["per_seed"]] == [3, 4]
    assert summary["sets"] == ["train.critic_grad_clip=5.0"] and summary["eval_episodes"] == 6
    for key in ("final_success_mean", "max_gap", "band_std_mean", "band_std_max"):
        assert key in summary
    assert "critic_grad_clip = 5.0" in (out / "seed3" / "config.toml").read_text()
    import imageio.v3 as iio

    band = iio.imread(out / "band.png")  # the seeds' curves: a drawn PNG, not a blank one
    assert band.ndim == 3 and band.reshape(-1, band.shape[-1]).std(axis=0).max() > 10
    stamp = (out / "seed3" / "policy.pt").stat().st_mtime_ns
    learner.main(argv)  # finished: evaluates again, trains nothing
    assert (out / "seed3" / "policy.pt").stat().st_mtime_ns == stamp


def test_a_set_without_its_table_is_refused(tmp_path: Path) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TOML)
    with pytest.raises(SystemExit, match="task.FIELD=VALUE or train.FIELD=VALUE"):
        learner.configured(str(cfg), ["critic_grad_clip=5.0"], None)


@pytest.mark.slow
def test_leaders_scores_each_actor_as_the_trainers_pick_does(tmp_path: Path) -> None:
    """``--leaders`` on a DAO study: its 100-episode pick scores are the trainer's own
    ``leader_success`` (final_leader_episodes = 100), one per actor."""
    cfg = tmp_path / "tiny_dao.toml"
    cfg.write_text(TOML.replace('algo = "matd3"', 'algo = "dao-matd3"\ndao_epsilon = 2\n'
                                'average_last = 0.5\nfinal_leader = "evaluated"\n'
                                'final_leader_episodes = 100'))
    out = tmp_path / "study"
    learner.main([str(cfg), "--out", str(out), "--seeds", "3", "--eval-episodes", "6",
                  "--leaders"])
    row = json.loads((out / "summary.json").read_text())["per_seed"][0]
    leaders = row["leaders"]
    assert leaders["pick_100"] == pytest.approx(row["train_final_eval"]["leader_success"])
    assert len(leaders["report"]) == len(leaders["pick_500_steps"]) == 2
    assert all(0.0 <= s <= 1.0 for s in leaders["report"] + leaders["pick_500"])
    assert "own" not in leaders  # DAO's final policy always has a leader


@pytest.mark.slow
def test_snapshot_band_evaluates_each_late_snapshot_on_the_studys_episodes(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """The snapshot band holds each late snapshot's own evaluation on the study's episodes
    (a stand-in evaluation: success = episode / 100, plus 0.5 for seed 4), ranked by episode,
    and its std is over the seeds at each rank."""
    calls = []

    def fake_evaluate(path, task, episodes, seed):
        calls.append((Path(path).name, episodes, seed))
        ep = int(Path(path).stem.removeprefix("policy_ep")) if "_ep" in Path(path).stem else 0
        bonus = 0.5 if "seed4" in str(path) else 0.0
        return {"success_rate": ep / 100 + bonus, "mean_steps_success": 1.0, "collision_rate": 0.0}

    monkeypatch.setattr(learner, "evaluate_policy", fake_evaluate)
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TOML)
    out = tmp_path / "study"
    learner.main([str(cfg), "--out", str(out), "--seeds", "3,4", "--eval-episodes", "6",
                  "--snapshot-band"])
    got = json.loads((out / "summary.json").read_text())["snapshot_band"]
    # episodes 4 and 8 were evaluated (eval_every 4); the last half is episode >= 4
    assert got["late_snapshots"] == 2
    assert got["success"] == [[0.04, 0.08], [0.54, 0.58]]
    assert math.isclose(got["band_std_max"], 0.25) and math.isclose(got["band_std_mean"], 0.25)
    assert ("policy_ep000008.pt", 6, learner.EVAL_SEED) in calls


@pytest.mark.slow
def test_the_delivered_band_rebuilds_what_each_run_delivers(tmp_path: Path) -> None:
    """``--delivered-band`` on a DAO study with the weight average and the final pick: the
    policy it rebuilds at a run's last episode is the run's own ``policy.pt`` (weights and
    leader), one policy per late evaluation, each evaluated on the study's episodes."""
    import torch

    cfg = tmp_path / "tiny_dao.toml"
    cfg.write_text(TOML.replace('algo = "matd3"', 'algo = "dao-matd3"\ndao_epsilon = 2\n'
                                'average_last = 0.5\nfinal_leader = "evaluated"')
                   .replace("episodes = 8", "episodes = 12"))
    out = tmp_path / "study"
    learner.main([str(cfg), "--out", str(out), "--seeds", "3,4", "--eval-episodes", "6",
                  "--delivered-band"])
    got = json.loads((out / "summary.json").read_text())["delivered_band"]
    assert (out / "delivered.png").stat().st_size > 10_000
    assert got["episodes"] == [8, 12] and got["late_snapshots"] == 2  # evaluations at 4, 8, 12
    assert len(got["success"]) == len(got["mean_steps_success"]) == 2
    for seed in (3, 4):
        made = torch.load(out / "delivered" / f"seed{seed}" / "policy_ep000012.pt",
                          weights_only=True)
        run = torch.load(out / f"seed{seed}" / "policy.pt", weights_only=True)
        assert made["leader"] == run["leader"]
        assert made["averaged_episodes"] == run["averaged_episodes"] == [8, 12]
        for key, value in run["actor"].items():
            assert torch.equal(made["actor"][key], value)
    std = np.array(got["success"]).std(axis=0)
    assert math.isclose(got["band_std_max"], std.max())
    # another delivery rule on the same runs: nothing trained, the policies made again by it
    before = (out / "delivered" / "seed3" / "policy_ep000012.pt").stat().st_mtime_ns
    learner.main([str(cfg), "--out", str(out), "--seeds", "3,4", "--eval-episodes", "6",
                  "--delivered-band", "--set", "train.final_leader=last"])
    assert json.loads((out / "delivered" / "rule.json").read_text())["final_leader"] == "last"
    made = torch.load(out / "delivered" / "seed3" / "policy_ep000012.pt", weights_only=True)
    snap = torch.load(out / "seed3" / "snapshots" / "policy_ep000012.pt", weights_only=True)
    assert made["leader"] == snap["leader"]  # Algorithm 1's last pick, not an evaluated one
    assert made["averaged_episodes"] == [8, 12]
    assert (out / "delivered" / "seed3" / "policy_ep000012.pt").stat().st_mtime_ns != before
