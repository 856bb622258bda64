"""The leader-history study (``python -m mamtp.studies.leader_history``): passivity and the
summary by hand, passivity against a second definition, and a tiny DAO study end to end."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from mamtp.studies import leader_history as lh
from mamtp.studies import learner


def test_passive_episodes_by_hand() -> None:
    # leader -1 at 400 (each its own), then 2, 0, 0, 1: the leader of snapshot t flies up to t + 1
    out = lh.passive_episodes([400, 500, 600, 700, 800], [-1, 2, 0, 0, 1], 3)
    assert out.tolist() == [[0, 0, 0], [0, 0, 0], [100, 100, 0], [0, 200, 100], [0, 300, 200]]


@given(st.lists(st.integers(-1, 2), min_size=1, max_size=12),
       st.lists(st.integers(1, 150), min_size=12, max_size=12))
def test_passive_episodes_count_from_the_last_time_an_actor_flew(
        leaders: list[int], gaps: list[int]) -> None:
    episodes = np.cumsum([0] + gaps)[: len(leaders)].tolist()
    out = lh.passive_episodes(episodes, leaders, 3)
    for t in range(len(leaders)):
        for k in range(3):
            flown = [u for u in range(t) if leaders[u] in (-1, k)]  # flew up to snapshot u + 1
            since = episodes[flown[-1] + 1] if flown else episodes[0]
            assert out[t, k] == episodes[t] - since


def test_summary_by_hand() -> None:
    # two runs, two actors, four snapshots from the first pick on
    a = {"episodes": [100, 200, 300, 400], "leader": [0, 1, 1, 0],
         "success": [[0.9, 0.5], [0.8, 0.6], [0.4, 1.0], [1.0, 0.2]]}
    b = {"episodes": [100, 200, 300, 400], "leader": [1, 1, 0, 0],
         "success": [[0.5, 0.7], [0.6, 0.9], [0.9, 0.3], [0.8, 0.8]]}
    out = lh.summarize([a, b])
    assert out["late_snapshots"] == 3  # episodes 200, 300 and 400 are >= 400 / 2
    # picked: a 0.9, 0.6, 1.0, 1.0; b 0.7, 0.9, 0.9, 0.8; late std of two = |a - b| / 2
    assert math.isclose(out["picked"]["band_std_mean"], (0.15 + 0.05 + 0.1) / 3)
    assert math.isclose(out["picked"]["band_std_max"], 0.15)
    # oracle (best actor): a 0.9, 0.8, 1.0, 1.0; b 0.7, 0.9, 0.9, 0.8
    assert math.isclose(out["oracle"]["band_std_mean"], (0.05 + 0.05 + 0.1) / 3)
    # a misses at 200 (0.6 against 0.8); every other pick is the best
    assert math.isclose(out["pick_is_best"], 7 / 8)
    assert math.isclose(out["pick_regret_mean"], 0.2 / 8)
    # passivity a: [0,0] [0,100] [100,0] [200,0]; b: [0,0] [100,0] [200,0] [0,100]
    bins = out["success_by_passive_episodes"]
    assert bins["0"]["count"] == 10 and math.isclose(bins["0"]["mean"], 0.66)
    assert bins["1-100"]["count"] == 4 and math.isclose(bins["1-100"]["mean"], 0.6)
    assert bins["101-300"]["count"] == 2 and math.isclose(bins["101-300"]["mean"], 0.95)
    assert bins["over 300"] == {"mean": None, "count": 0}


@pytest.mark.parametrize("bad", [[], ["seed0"]])
def test_a_study_without_finished_runs_is_refused(tmp_path: Path, bad: list[str]) -> None:
    for name in bad:
        (tmp_path / name).mkdir()
    with pytest.raises(SystemExit, match="no finished run"):
        lh.main([str(tmp_path)])


TOML = """[task]
n_pursuers = 2
n_evaders = 2
max_steps = 20
[train]
algo = "dao-matd3"
episodes = 24
batch_size = 32
replay_size = 200
hidden = [8]
num_envs = 4
warmup_steps = 64
updates_per_step = 0.25
dao_epsilon = 4
eval_every = 4
eval_episodes = 2
checkpoint_every = 8
"""


@pytest.mark.slow
def test_a_tiny_dao_study_end_to_end(tmp_path: Path) -> None:
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TOML)
    out = tmp_path / "study"
    learner.main([str(cfg), "--out", str(out), "--seeds", "3,4", "--eval-episodes", "4"])
    lh.main([str(out), "--episodes", "6", "--seed", "5"])
    got = json.loads((out / "leader_history.json").read_text())
    assert set(got["runs"]) == {"seed3", "seed4"}
    run = got["runs"]["seed3"]
    k = run["first_pick"]
    assert run["leader"][k] >= 0 and all(v == -1 for v in run["leader"][:k])
    # each actor's success as leader is an evaluation of that snapshot with that leader
    from mamtp.training.checkpoint import read_policy, snapshots
    from mamtp.training.config import read_run_config
    from mamtp.training.evaluate import actor_policy

    from mamtp_mj.evaluation.episodes import evaluate_2d

    task, _ = read_run_config(out / "seed3" / "config.toml")
    e, path = snapshots(out / "seed3")[-1]
    assert e == run["episodes"][-1]
    pf = read_policy(path)
    direct = [evaluate_2d(task, actor_policy(pf.actor, m), 6, seed=5)["success_rate"]
              for m in range(2)]
    assert run["success"][-1] == pytest.approx(direct)
    for key in ("picked", "oracle", "chance", "pick_is_best", "success_by_passive_episodes"):
        assert key in got
    assert (out / "leader_history.png").stat().st_size > 1000

    # a study whose runs never picked a leader (MATD3) is refused in one line, before any work
    import shutil

    import torch

    matd3 = tmp_path / "matd3" / "seed0"
    (matd3 / "snapshots").mkdir(parents=True)
    for name in ("run.json", "config.toml"):
        shutil.copy(out / "seed3" / name, matd3 / name)
    payload = torch.load(path, weights_only=True)
    torch.save({**payload, "leader": -1}, matd3 / "snapshots" / "policy_ep000004.pt")
    with pytest.raises(SystemExit, match="no snapshot has a leader"):
        lh.main([str(matd3.parent)])
