"""Training curves in TensorBoard, beside metrics.csv: the same numbers at the same episodes."""

from __future__ import annotations

import csv

import pytest
from mamtp.training.config import TrainConfig
from mamtp.training.run import train

from mamtp_mj.task import TaskConfig

TASK = TaskConfig(max_steps=20)
CFG = TrainConfig(episodes=8, batch_size=32, replay_size=300, hidden=(16,), num_envs=2,
                  warmup_steps=16, eval_every=4, eval_episodes=2, checkpoint_every=4)


@pytest.mark.slow
def test_every_evaluation_is_a_tensorboard_scalar_equal_to_its_metrics_row(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    train((TASK, CFG), tmp_path / "run", seed=0, progress=False, tensorboard=True)
    events = EventAccumulator(str(tmp_path / "run" / "tensorboard"))
    events.Reload()
    rows = list(csv.DictReader((tmp_path / "run" / "metrics.csv").read_text().splitlines()))
    logged = events.Scalars("success_rate")
    assert [e.step for e in logged] == [int(r["episode"]) for r in rows] == [4, 8]
    assert [e.value for e in logged] == [float(r["success_rate"]) for r in rows]
    assert "return_p0" in events.Tags()["scalars"]


@pytest.mark.slow
def test_without_the_flag_no_tensorboard_folder_is_written(tmp_path):
    train((TASK, CFG), tmp_path / "run", seed=0, progress=False)
    assert not (tmp_path / "run" / "tensorboard").exists()
