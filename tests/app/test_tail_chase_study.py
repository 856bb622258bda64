"""The tail-chase study (``python -m mamtp.studies.tail_chase``): where two traces part, the
replays, the tail figures, the files, one-line refusals of bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp.studies import tail_chase as tc
from mamtp_mj.evaluation.episodes import episode_seed
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.sim2d.pursuit2d import Pursuit2D
from mamtp_mj.task import TaskConfig

TASK = TaskConfig(relative_speed=1.0, max_steps=25)


def _two_d(task: TaskConfig = TASK, episodes: int = 2) -> tuple[list[dict], list[int]]:
    seeds = [episode_seed(0, e) for e in range(episodes)]
    env = Pursuit2D(task, num_envs=episodes, auto_reset=False)
    return tc.record(env, pure_pursuit_policy(task), seeds), seeds


@given(t=st.integers(1, 40), n=st.integers(1, 4), hold=st.integers(1, 6))
@settings(max_examples=60, deadline=None)
def test_identical_traces_never_part(t, n, hold):
    a = np.random.default_rng(t).normal(size=(t, n, 2))
    assert tc.parting_step(a, a.copy(), 0.0, "p_pos", hold) is None


@given(t=st.integers(2, 40), k=st.integers(0, 39), hold=st.integers(1, 6),
       gap=st.floats(0.6, 5.0))
@settings(max_examples=80, deadline=None)
def test_traces_that_differ_from_step_k_part_at_k(t, k, hold, gap):
    k = k % t
    a = np.zeros((t, 3, 2))
    b = a.copy()
    b[k:, 1, 0] = gap  # pursuer 1 is gap m off from step k on, to the end
    assert tc.parting_step(a, b, 0.5, "p_pos", hold) == k
    assert tc.parting_step(a, b, gap + 0.1, "p_pos", hold) is None


def test_a_blip_shorter_than_hold_is_no_parting_and_headings_wrap():
    a = np.zeros((20, 2))
    b = a.copy()
    b[3:5] = 2.0  # two steps over: not held for 5
    b[10:] = 2.0  # held from 10
    assert tc.parting_step(a, b, 1.0, "p_head", hold=5) == 10
    assert tc.parting_step(a, b, 1.0, "p_head", hold=1) == 3
    pi = np.full((4, 2), np.pi)
    assert tc.parting_step(pi, -pi, 0.1, "p_head") is None  # the same heading
    assign = np.zeros((6, 3), dtype=int)
    other = assign.copy()
    other[2:, 0] = 1
    assert tc.parting_step(assign, other, 0.5, "assignment") == 2


def test_partings_name_the_quantity_that_parts_first():
    two, _ = _two_d()
    three = {k: (v.copy() if isinstance(v, np.ndarray) else v) for k, v in two[0].items()}
    three["action"][4:] += 1.0  # the action off by 1 from step 4
    three["p_pos"][9:] += 1.0
    part = tc.partings(two[0], three, hold=3)
    assert part["steps"]["action"] == 4 and part["steps"]["p_pos"] == 9
    assert part["first"] == ["action"] and part["parting"] == 9
    three["obs"][6:, :, 2] += 1.0  # the last-turn entry of the observation, from step 6
    three["obs"][8:, :, 3] += 1.0
    assert tc.partings(two[0], three, hold=3)["obs_first"] == [2]
    assert tc.partings(two[0], two[0])["parting"] is None


def test_the_replays_of_a_2d_trace_are_exact():
    task = TaskConfig(relative_speed=1.0, max_steps=25)
    traces, seeds = _two_d(task)
    for tr, seed in zip(traces, seeds, strict=True):
        rep = tc.replay(tr, task, pure_pursuit_policy(task))
        np.testing.assert_array_equal(rep["action_true"], tr["action"])  # no estimate in 2D
        assert np.all(rep["est_error"] == 0.0)
        assert np.max(rep["lag_p"]) < 1e-12 and np.max(rep["lag_e"]) < 1e-12  # the 2D model itself
        ol = tc.open_loop_2d(task, seed, tr["action"])
        np.testing.assert_array_equal(ol["p_pos"], tr["p_pos"])
        np.testing.assert_array_equal(ol["e_pos"], tr["e_pos"])


def test_tail_figures_of_a_hand_built_chase():
    t, dt = 6, TASK.dt
    # one pursuer (of 3) closes 0.1 m per step on the only evader left, the others far away
    e_pos = np.zeros((t + 1, 3, 2))
    e_pos[:, 0] = [3.0, 0.0]
    p_pos = np.full((t + 1, 3, 2), -3.0)
    p_pos[:, 0, 0] = 3.0 - (2.0 - 0.1 * np.arange(t + 1))
    p_pos[:, 0, 1] = 0.0
    alive = np.zeros((t + 1, 3), dtype=bool)
    alive[:, 0] = True
    v = np.zeros((t + 1, 3, 2))
    v[:, :, 0] = 1.0
    action = np.tile([1.0, -1.0, 0.0], (t, 1))
    action[1::2] *= -1.0  # pursuers 0 and 1 flip full left / full right every step
    trace = {"e_alive": alive, "e_pos": e_pos, "p_pos": p_pos, "p_vel": v, "v_cmd": v[:t],
             "action": action}
    s = tc.tail_stats(trace, TASK)
    assert s["tail_steps"] == t
    assert s["closing_speed"] == pytest.approx(0.1 / dt)
    assert s["tail_distance"] == pytest.approx(np.mean(2.0 - 0.1 * np.arange(1, t + 1)))
    assert s["speed"] == pytest.approx(1.0) and s["turn_lag"] == pytest.approx(0.0, abs=1e-6)
    assert s["chatter"] == pytest.approx(2 / 3)  # two of the three pursuers flip at every step
    assert s["action_rms"] == pytest.approx(np.sqrt(2 / 3))
    alive[:, 1] = True  # two evaders left: no tail
    assert tc.tail_stats(trace, TASK)["tail_steps"] is None


@pytest.mark.slow
def test_the_study_writes_its_json_table_and_plot(tmp_path):
    out = tmp_path / "tc"
    args = ["--episodes", "2", "--out", str(out), "--checkpoint", "shipped=",
            "--set", "max_steps=6"]
    assert tc.main(args) == 0
    data = json.loads((out / "tail_chase.json").read_text())
    assert {"command", "episodes", "seed", "sensors", "thresholds", "hold", "policies"} <= set(data)
    p = data["policies"][0]
    assert p["name"] == "shipped" and len(p["episodes"]) == 2
    row = p["episodes"][0]
    assert {"parting", "first", "steps", "open_loop_parting", "action_changed_by_estimate",
            "lag_p", "tail_2d", "tail_3d"} <= set(row)
    assert row["steps_3d"] == 6 and row["outcome_3d"] == "timeout"
    assert set(p["summary"]) == {"lost", "kept"} and {"alpha", "tau"} <= set(p["lag_fit"])
    assert "| runs part (step) |" in (out / "tail_chase.md").read_text()
    assert (out / "tail_chase.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [q.name for q in out.iterdir() if q.name.startswith(".")]


@pytest.mark.parametrize(("args", "needle"), [
    (["--checkpoint", "x"], "is not NAME=PATH"),
    (["--checkpoint", "x=missing.pt"], "does not exist"),
    (["--sensors", "lidar"], "--sensors 'lidar'"),
    (["--episodes", "0"], "need episodes >= 1"),
])
def test_bad_input_is_refused_before_any_episode(args, needle, capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        tc.main([*args, "--out", str(tmp_path / "never")])
    assert exc.value.code == 2 and needle in capsys.readouterr().err
    assert not (tmp_path / "never").exists()


def test_the_2d_model_restarted_from_its_own_state_flies_the_same_end():
    task = TaskConfig(relative_speed=0.8, max_steps=60)
    traces, seeds = _two_d(task)
    policy = pure_pursuit_policy(task)
    for tr, seed in zip(traces, seeds, strict=True):
        for k in (0, 7, tr["steps"] - 1):
            again = tc.restart_2d(task, policy, tr, k, seed)
            assert again == {"outcome": tr["outcome"], "steps": tr["steps"] - k}


@given(alpha=st.floats(0.05, 0.95), seed=st.integers(0, 100))
@settings(max_examples=30, deadline=None)
def test_the_lag_fit_recovers_a_first_order_lag(alpha, seed):
    rng = np.random.default_rng(seed)
    cmd = rng.normal(size=(40, 3, 2))
    vel = np.zeros((41, 3, 2))
    for k in range(40):
        vel[k + 1] = vel[k] + alpha * (cmd[k] - vel[k])
    fit = tc.identify_lag([{"p_vel": vel, "v_cmd": cmd}], 0.1)
    assert fit["alpha"] == pytest.approx(alpha, rel=1e-9) and fit["rms"] < 1e-9
    assert fit["tau"] == pytest.approx(-0.1 / np.log(1 - alpha), rel=1e-9)
