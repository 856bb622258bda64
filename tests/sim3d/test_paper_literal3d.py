"""The ``paper_literal`` preset in MuJoCo (docs/design.md §2): the policy at 2 Hz, 250 physics
steps of 2 ms per policy step, the same command chain; the quads follow the 2D commands."""

from __future__ import annotations

import numpy as np
import pytest

from mamtp_mj.evaluation.episodes import episode_seed
from mamtp_mj.evaluation.parity import random_command_parity
from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.rules.events import Outcome
from mamtp_mj.sim3d.pursuit3d import Pursuit3D, SimConfig
from mamtp_mj.task import load_task

LITERAL = load_task("paper_literal")
STEP = LITERAL.pursuer_speed * LITERAL.dt  # 0.58 m per policy step


def test_a_policy_step_is_250_physics_steps_and_an_episode_starts_at_speed():
    env = Pursuit3D(LITERAL.replace(n_pursuers=2, n_evaders=2), sensors="ideal")
    assert env.dynamics.physics_per_step == 250
    env.reset(seed=[episode_seed(0, 0)])
    speed = np.linalg.norm(env.true_state()[:2, 7:9], axis=1)  # pursuers: flying start
    np.testing.assert_allclose(speed, LITERAL.pursuer_speed, rtol=1e-6)
    obs, *_ , info = env.step(np.zeros((1, 2)))
    assert info["outcome"][0] == Outcome.RUNNING
    assert info["tracking_error"] < 0.1 * STEP and info["altitude_error"] < 0.05


@pytest.mark.slow
def test_random_commands_at_2_hz_fly_the_2d_path_and_stay_in_the_arena():
    """60 s (120 policy steps) of random turn commands, rtk sensors, APF off: a turn of up to
    pi/10 held for 0.5 s asks less of the quad than one every 0.1 s (measured RMS 0.052 m at
    seed 1, 0.068 m at seed 2, the walk on the border 91 % and 94 % of the time, against
    0.111 m for the default task at seed 1; docs/design.md §2)."""
    out = random_command_parity(seed=1, seconds=60.0, sensors="rtk", base=LITERAL)
    assert out["steps"] == 120 and out["border_fraction"] > 0.05
    assert out["parity_rms_m"] <= 0.1
    assert out["max_radius_m"] < LITERAL.arena_radius


@pytest.mark.slow
def test_scripted_pursuit_at_2_hz_tracks_its_commands():
    # the command chain alone: the safety layer acts once per policy step, and a 0.5 s step is
    # too coarse for it (docs/safety.md, "At 2 Hz")
    task = LITERAL.replace(relative_speed=0.8, allocation="policy1")
    env = Pursuit3D(task, sensors="rtk", sim=SimConfig(safety="off"))
    policy = pure_pursuit_policy(task)
    obs = env.reset(seed=[episode_seed(0, 0)])
    track, alt = [], []
    while env.active[0]:
        obs, _, _, _, info = env.step(policy(obs))
        track.append(info["tracking_error"])
        alt.append(info["altitude_error"])
    assert info["outcome"][0] in (Outcome.SUCCESS, Outcome.COLLISION)  # no crash, no timeout
    assert np.mean(track) < 0.25 * STEP and max(alt) < 0.1
