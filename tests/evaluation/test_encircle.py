"""The scripted encircle pursuer (docs/fast_evaders.md): it reads only each pursuer's own
observation, spreads pursuers sharing a target to different sides, inverts the APF, and
catches faster evaders that PN does not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.evaluation.scripted import (
    apf_heading,
    encircle_goal,
    encircle_policy,
    interception_time,
    proportional_navigation_policy,
    read_observation,
)
from mamtp_mj.rules.events import observe
from mamtp_mj.rules.motion import apf_repulsion, pursuer_velocity
from mamtp_mj.task import TaskConfig

TASK = TaskConfig(n_pursuers=3, n_evaders=1, relative_speed=1.2, observe_rates=True)


def _obs(task, p, head, e, e_before=None):
    """Observations of one environment: pursuers ``p`` [n, 2] (m) with headings ``head`` [n],
    evaders ``e`` [m, 2], every pursuer on evader 0; one step ago each pursuer was one step
    length behind along its heading and the evaders at ``e_before`` (default: where they are)."""
    p, head, e = (np.asarray(a, float)[None] for a in (p, head, e))
    step = task.pursuer_speed * task.dt
    before = p - step * np.stack([np.cos(head), np.sin(head)], axis=-1)
    e0 = e if e_before is None else np.asarray(e_before, float)[None]
    assign = np.zeros(p.shape[:2], dtype=np.int64)
    return observe(task, p, head, np.zeros_like(head), e, assign, before, e0, np.array([False]))


def test_pursuers_sharing_a_target_from_one_side_spread_to_different_sides():
    # three pursuers 2 m west of a still target, 0.8 m apart (no APF repulsion: D_cz = 0.7 m),
    # each heading straight at it
    p = np.array([[-2.0, 0.8], [-2.0, 0.0], [-2.0, -0.8]])
    head = np.arctan2(-p[:, 1], -p[:, 0])
    obs = _obs(TASK, p, head, [[0.0, 0.0]])
    seen = read_observation(obs, TASK)
    goal = encircle_goal(seen, TASK)[0]  # relative to each pursuer, over R
    side = seen.target[0, :, 0] * goal[:, 1] - seen.target[0, :, 1] * goal[:, 0]
    assert side[0] > 0.01 and side[2] < -0.01 and abs(side[1]) < 1e-9  # left, right, straight
    action = encircle_policy(TASK)(obs)[0]
    assert action[0] > 0.1 and action[2] < -0.1 and abs(action[1]) < 1e-6  # so they turn


def test_a_lone_pursuer_on_a_still_target_flies_straight_at_it():
    task = TaskConfig(n_pursuers=1, n_evaders=1, relative_speed=1.2, observe_rates=True)
    obs = _obs(task, [[-2.0, 0.0]], [0.0], [[0.0, 0.0]])
    assert abs(encircle_policy(task)(obs)[0, 0]) < 1e-9


def test_the_front_pursuer_heads_for_the_interception_point():
    # the target moves north at 1.2 v_p; the north pursuer is the front one and leads it more
    step = TASK.pursuer_speed * TASK.dt
    e, e0 = [[0.0, 0.0]], [[0.0, -1.2 * step]]
    obs = _obs(TASK, [[-2.0, 1.0], [-2.0, 0.0], [-2.0, -1.0]], [0.0, 0.0, 0.0], e, e0)
    seen = read_observation(obs, TASK)
    np.testing.assert_allclose(seen.target_step[0], [[0.0, 1.2 * step / 5.0]] * 3, atol=1e-6)
    goal = encircle_goal(seen, TASK)[0] * TASK.arena_radius + [[-2.0, 1.0], [-2.0, 0.0],
                                                              [-2.0, -1.0]]
    assert goal[0, 1] > 1.0 and abs(goal[0, 0]) < 1e-6  # on the target's path, ahead of it


def test_interception_time_hand_case():
    # target 1 ahead moving sideways 0.05 per step, pursuer 0.1 per step: 1 + 0.0025 t^2 = 0.01 t^2
    t = interception_time(np.array([1.0, 0.0]), np.array([0.0, 0.05]), 0.1)
    assert t == pytest.approx(1.0 / np.sqrt(0.0075))
    assert interception_time(np.array([1.0, 0.0]), np.array([0.2, 0.0]), 0.1) == np.inf  # runs away
    assert interception_time(np.array([0.0, 0.0]), np.array([0.2, 0.0]), 0.1) == 0.0


def test_apf_heading_makes_the_apf_velocity_point_where_asked():
    rng = np.random.default_rng(0)
    task = TaskConfig(n_pursuers=3, n_evaders=1, observe_rates=True)
    checked = 0
    for _ in range(50):
        p = rng.uniform(-1.0, 1.0, (3, 2))  # often within D_cz = 0.7 m of each other
        obs = _obs(task, p, rng.uniform(-np.pi, np.pi, 3), rng.uniform(-4.0, 4.0, (1, 2)))
        seen = read_observation(obs, task)
        want = rng.normal(size=(1, 3, 2))
        heading = apf_heading(want, seen, task)
        target = p + seen.target[0] * task.arena_radius
        v = pursuer_velocity(p[None], heading, target[None], task)
        want_unit = want / np.linalg.norm(want, axis=-1, keepdims=True)
        to_target = (target - p) / np.linalg.norm(target - p, axis=-1, keepdims=True)
        c = task.apf_alpha * apf_repulsion(p, task) + task.apf_beta * to_target
        reachable = np.linalg.norm(c, axis=-1) < task.apf_gamma  # every direction reachable
        np.testing.assert_allclose((v / task.pursuer_speed)[0][reachable], want_unit[0][reachable],
                                   atol=1e-6)
        checked += int(reachable.sum())
    assert checked >= 50  # of the 150 pursuer directions asked for


def test_each_pursuer_reads_only_its_own_observation():
    rng = np.random.default_rng(1)
    task = TaskConfig(n_pursuers=4, n_evaders=2, relative_speed=1.2, observe_rates=True)
    obs = rng.uniform(-0.9, 0.9, (5, 4, task.obs_dim)).astype(np.float32)
    act = encircle_policy(task)(obs)
    other = obs.copy()
    other[:, 1:] = rng.uniform(-0.9, 0.9, other[:, 1:].shape)
    assert np.array_equal(encircle_policy(task)(other)[:, 0], act[:, 0])
    assert act.shape == (5, 4) and np.all(np.abs(act) <= 1.0)


def test_encircle_needs_the_rate_entries():
    with pytest.raises(ValueError, match="observe_rates"):
        encircle_policy(TaskConfig())


@pytest.mark.slow
def test_encircle_catches_a_faster_evader_that_pn_loses():
    # 3 pursuers against 1 evader at relative speed 1.2, 40 episodes of tuning seed 100
    enc = evaluate_2d(TASK, encircle_policy(TASK), 40, seed=100, num_envs=40)
    pn = evaluate_2d(TASK, proportional_navigation_policy(TASK), 40, seed=100, num_envs=40)
    assert enc["success_rate"] >= pn["success_rate"] + 0.4
    assert enc["collision_rate"] <= 0.05


def test_the_cli_accepts_policy_encircle_in_2d(capsys):
    from mamtp.cli import main

    code = main(["eval", "--policy", "encircle", "--episodes", "3", "--seed", "100", "--json",
                 "--set", "n_evaders=1", "--set", "relative_speed=1.2"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    assert out["policy"] == "scripted encircle" and out["task"]["observe_rates"] is True
    assert out["episodes"] == 3 and out["task"]["relative_speed"] == 1.2


@pytest.mark.slow
@pytest.mark.mujoco
def test_encircle_flies_in_mujoco():
    from mamtp_mj.evaluation.eval3d import evaluate_3d

    out = evaluate_3d(TASK, encircle_policy(TASK), 2, seed=100, workers=1)
    assert out["episodes"] == 2 and out["crash_rate"] == 0.0
    assert out["success_rate"] + out["collision_rate"] + out["timeout_rate"] == pytest.approx(1.0)
