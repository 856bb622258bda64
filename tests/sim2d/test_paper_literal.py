"""The ``paper_literal`` preset (docs/design.md §2): the paper's scene read literally, 0.116 R
and pi/10 rad per step, flown over dt = 0.5 s steps at 1.16 m/s and pi/5 rad/s.

Which quantities scale with dt, and why the 2D episodes are those of the default task with
``pursuer_speed = 5.8`` (dt = 0.1 s):
- the 2D model only ever uses speed x dt and turn rate x dt, the lengths moved and the angle
  turned in one step: pursuer 1.16 x 0.5 = 5.8 x 0.1 = 0.58 m, evader relative_speed times
  that, w_max = pi/5 x 0.5 = pi x 0.1 = pi/10 rad; so those two fields change with dt;
- every other time-like field counts policy steps (``max_steps``, ``reassign_every``), and the
  observation's rate entries are per step over per-step scales (LOS change over w_max, range
  change over the step length), so they keep their values;
- lengths (capture radius, body, D_cz, start discs, circle radii) are in metres and the reward
  is per step on lengths over R: unchanged.
The two tasks then differ only by how v x dt is rounded (1.16 x 0.5 against 5.8 x 0.1 is the
same 0.58, but v cos(phi) x dt is not always the same float), so positions agree to rounding
error (1e-9 m here) and every discrete quantity (outcomes, steps, captures, assignments, who
is alive) exactly.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.evaluation.scripted import pure_pursuit_policy
from mamtp_mj.sim2d.pursuit2d import Pursuit2D
from mamtp_mj.task import TaskConfig, load_task

LITERAL_SPEED = 5.8  # m/s at dt = 0.1 s: 0.58 m = 0.116 R per step
POS_TOL = 1e-9  # m: rounding error of v x dt, accumulated over an episode
DISCRETE = ("steps", "captures", "assignment", "e_alive", "active", "reassignments")


def literal_pair(**fields) -> tuple[TaskConfig, TaskConfig]:
    """The preset with ``fields`` changed, and the default task with the same fields at 5.8 m/s."""
    return (load_task("paper_literal").replace(**fields),
            TaskConfig(pursuer_speed=LITERAL_SPEED, **fields))


def test_the_preset_is_the_papers_scene_at_2_hz():
    lit, fast = literal_pair()
    assert (lit.dt, lit.pursuer_speed, lit.max_turn_rate) == (0.5, 1.16, pytest.approx(math.pi / 5))
    assert lit.pursuer_speed * lit.dt == pytest.approx(0.116 * lit.arena_radius)  # 0.116 R
    assert lit.max_turn_per_step == pytest.approx(math.pi / 10)
    # per step, the two tasks are one: the step lengths, the turn limit, the step counts
    for name in ("max_turn_per_step", "max_steps", "reassign_every"):
        assert getattr(lit, name) == pytest.approx(getattr(fast, name)), name
    assert lit.evader_speed * lit.dt == pytest.approx(fast.evader_speed * fast.dt)
    rest = {k: v for k, v in lit.to_dict().items() if k not in ("dt", "pursuer_speed", "max_turn_rate")}
    assert rest == {k: v for k, v in TaskConfig().to_dict().items() if k in rest}  # the default


def compare(a: Pursuit2D, b: Pursuit2D, obs: list[np.ndarray], steps: list[tuple],
            atol: float) -> None:
    """Assert that two episodes agree: discrete quantities exactly, positions, headings,
    rewards and observations to ``atol`` (m, rad, reward units)."""
    for name in DISCRETE:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    if steps:
        np.testing.assert_array_equal(steps[0][-1]["outcome"], steps[1][-1]["outcome"])
        for k in (1, 2, 3):  # rewards, terminated, truncated
            np.testing.assert_allclose(steps[0][k], steps[1][k], rtol=0, atol=atol)
    for name in ("p_pos", "e_pos", "p_head", "ep_return"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=0, atol=atol,
                                   err_msg=name)
    np.testing.assert_allclose(obs[0], obs[1], rtol=0, atol=max(atol, 1e-6))  # float32


def fly(lit: TaskConfig, fast: TaskConfig, seed: int, num_envs: int = 4, noise: float = 0.3,
        resync: bool = True) -> int:
    """Fly both tasks on the same episodes (seeds) and actions (pure pursuit on the preset's
    observation plus seeded noise), comparing them after every step; returns the steps flown.

    ``resync``: before every step the 5.8 m/s episode takes the preset's state (its
    ``state_dict``), so each step is compared from one state (rounding error 1e-12 m, not
    grown by an episode's chaos: a repulsive evader near a pursuer amplifies it); without it
    the two episodes run apart from their first state on (1e-6 m)."""
    envs = [Pursuit2D(t, num_envs=num_envs, seed=seed, auto_reset=False) for t in (lit, fast)]
    obs = [env.reset() for env in envs]
    compare(*envs, obs, [], atol=0.0)  # the same starts, bit for bit
    policy, rng, steps = pure_pursuit_policy(lit), np.random.default_rng(seed), 0
    while envs[0].active.any():
        if resync:
            envs[1].load_state_dict(envs[0].state_dict())
        act = policy(obs[0]) + rng.normal(0.0, noise, size=(num_envs, lit.n_pursuers))
        results = [env.step(act) for env in envs]
        obs = [r[0] for r in results]
        compare(*envs, obs, results, atol=1e-9 if resync else 1e-6)
        steps += 1
    return steps


@pytest.mark.slow
@settings(max_examples=20, deadline=None)
@given(n=st.sampled_from([2, 3, 4, 6]), allocation=st.sampled_from(
    ["policy1", "policy2", "policy3", "policy3-sample"]),
    path=st.sampled_from(["repulsive", "circle", "concentric"]),
    speed=st.sampled_from([0.8, 1.0, 1.2]), rates=st.booleans(), seed=st.integers(0, 2**31))
def test_every_2d_step_equals_that_at_pursuer_speed_5_8(n, allocation, path, speed, rates, seed):
    fields = dict(n_pursuers=n, n_evaders=n, allocation=allocation, evader_path=path,
                  relative_speed=speed, observe_rates=rates, max_steps=150)
    assert fly(*literal_pair(**fields), seed) >= 1


@pytest.mark.parametrize(("n", "allocation"), [(2, "policy1"), (3, "policy3"), (4, "policy1")])
def test_pursuit_episodes_equal_the_5_8_ones_to_their_end(n, allocation):
    lit, fast = literal_pair(n_pursuers=n, n_evaders=n, relative_speed=0.8, allocation=allocation)
    assert fly(lit, fast, seed=7, num_envs=6, noise=0.0, resync=False) > 20


@pytest.mark.slow
def test_mamtp_eval_takes_the_preset_and_flies_the_5_8_episodes(capsys):
    import json

    from mamtp.cli import main

    runs = []
    for task_args in (["--task", "paper_literal"], ["--set", "pursuer_speed=5.8"]):
        assert main(["eval", "--policy", "pursuit", *task_args, "--set", "relative_speed=0.8",
                     "--episodes", "4", "--json"]) == 0
        runs.append(json.loads(capsys.readouterr().out))
    lit, fast = runs
    assert (lit["task"]["dt"], fast["task"]["dt"]) == (0.5, 0.1)
    for key in ("success_rate", "collision_rate", "mean_steps", "mean_captures"):
        assert lit[key] == fast[key], key
