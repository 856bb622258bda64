"""The task's episode apart from its dynamics: one ``PursuitEpisode`` driving any ``Dynamics``.

A scripted fake dynamics drives the episode through hand-checked captures, collisions, crashes,
timeouts and restarts; the 2D kinematics implement the interface (the MuJoCo one:
tests/sim3d/test_pursuit3d.py).
"""

from __future__ import annotations

import inspect
from collections.abc import Sequence

import numpy as np
import pytest

from mamtp_mj.episode import Dynamics, Frame, Motion, PursuitEpisode
from mamtp_mj.rules.events import Outcome, observe
from mamtp_mj.sim2d.pursuit2d import Kinematics2D, Pursuit2D
from mamtp_mj.task import TaskConfig

PROTOCOL_METHODS = ("reset", "advance", "perceived", "perceived_before", "step_info")


class ScriptedDynamics:
    """Moves the agents to scripted positions, one entry per ``advance`` call; records the calls.

    A script entry: ``{"p": [B, n, 2], "e": [B, m, 2], "contact": [B], "crashed": [B]}``, a
    missing key keeps the present value (no contact, no crash). Perceives the truth, the
    evaders in reverse order with ``swap``."""

    def __init__(self, num_envs: int, script: Sequence[dict], swap: bool = False) -> None:
        self.num_envs = num_envs
        self.script = list(script)
        self.swap = swap
        self.resets: list[list[int]] = []
        self.frames: list[Frame] = []

    def reset(self, idx: np.ndarray, frame: Frame, rngs: Sequence[np.random.Generator]) -> None:
        assert len(rngs) == self.num_envs
        self.resets.append([int(b) for b in idx])

    def advance(self, frame: Frame, act: np.ndarray, target0: np.ndarray) -> Motion:
        self.frames.append(frame)
        s = self.script.pop(0)
        none = np.zeros(self.num_envs, dtype=bool)
        return Motion(frame.p_head + 0.1 * act,
                      np.asarray(s.get("p", frame.p_pos), dtype=np.float64),
                      np.asarray(s.get("e", frame.e_pos), dtype=np.float64),
                      np.asarray(s.get("contact", none)), np.asarray(s.get("crashed", none)))

    def perceived(self, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
        return frame.p_pos, frame.e_pos[:, ::-1] if self.swap else frame.e_pos

    def perceived_before(self, frame: Frame, recorded):
        return recorded

    def step_info(self, frame: Frame) -> dict:
        return {"advances": len(self.frames)}


def _episode(task, fake, auto_reset=False) -> PursuitEpisode:
    env = PursuitEpisode(task, fake, seed=0, auto_reset=auto_reset)
    env.reset()
    return env


def _place(env, p_pos, e_pos, assignment):
    env.p_pos[:] = p_pos
    env.p_head[:] = 0.0
    env.e_pos[:] = e_pos
    env.assignment[:] = assignment


def test_the_2d_dynamics_implement_the_interface():
    task = TaskConfig()
    dyn = Kinematics2D(task, 2)
    assert isinstance(dyn, Dynamics) and dyn.num_envs == 2
    for name in PROTOCOL_METHODS:
        assert (list(inspect.signature(getattr(dyn, name)).parameters)
                == list(inspect.signature(getattr(Dynamics, name)).parameters)[1:]), name
    assert not isinstance(object(), Dynamics)


def test_the_simulators_are_the_one_episode_with_their_dynamics():
    task = TaskConfig()
    plain = Pursuit2D(task, 2, seed=0)
    assert isinstance(plain, PursuitEpisode) and type(plain.dynamics) is Kinematics2D
    assert PursuitEpisode.step is Pursuit2D.step  # no copy of the rules


def test_capture_reassignment_success_and_auto_reset_by_hand():
    # one pursuer, two evaders: it closes on evader 0, sweeps through it, then ends on evader 1
    task = TaskConfig(n_pursuers=1, n_evaders=2, reassign_every=100, max_steps=50)
    r = task.arena_radius
    fake = ScriptedDynamics(1, [{"p": [[[0.2, 0.0]]]},  # 0.8 m from evader 0: closer
                                {"p": [[[1.9, 0.0]]]},  # swept through evader 0 at (1, 0)
                                {"p": [[[-2.8, 0.0]]]}])  # ends 0.2 m from evader 1 at (-3, 0)
    env = _episode(task, fake, auto_reset=True)
    assert fake.resets == [[0]]
    _place(env, [[[0.0, 0.0]]], [[[1.0, 0.0], [-3.0, 0.0]]], [[0]])
    obs, rew, term, trunc, info = env.step(np.zeros((1, 1)))
    assert rew[0, 0] == pytest.approx(task.scene_diameter - 0.8 / r)  # Eq. 6, closer: 2 - d/R
    assert info["outcome"][0] == Outcome.RUNNING and not term[0] and not trunc[0]
    assert info["advances"] == 1 and fake.frames[0].fresh[0]
    _, rew, term, _, info = env.step(np.zeros((1, 1)))
    assert rew[0, 0] == task.r_captor and not term[0] and not fake.frames[1].fresh[0]
    assert info["captures"][0] == 1 and list(env.e_alive[0]) == [False, True]
    assert env.assignment[0, 0] == 1 and info["reassignments"][0] == 1  # reassigned at once
    obs, rew, term, _, info = env.step(np.zeros((1, 1)))
    assert rew[0, 0] == task.r_captor and term[0] and info["outcome"][0] == Outcome.SUCCESS
    assert info["episode_steps"][0] == 3 and info["captures"][0] == 2
    assert fake.resets == [[0], [0]] and env.steps[0] == 0 and env.e_alive.all()  # restarted
    assert not np.array_equal(obs, info["final_obs"])
    np.testing.assert_array_equal(obs, env.observe())


def test_collision_contact_and_crash_outcomes_by_hand():
    # four environments of two pursuers, the evader far away; in one step: a swept crossing,
    # a contact reported by the dynamics, a crash, and a crash with a contact
    task = TaskConfig(n_pursuers=2, n_evaders=1)
    start = np.array([[-0.5, 0.0], [0.5, 0.0]])
    p1 = np.repeat(start[None], 4, axis=0) + [0.0, 0.1]  # parallel: 1 m apart, no collision
    p1[0] = [[0.5, 0.0], [-0.5, 0.0]]  # env 0: they cross
    step = {"p": p1, "contact": np.array([False, True, False, True]),
            "crashed": np.array([False, False, True, True])}
    fake = ScriptedDynamics(4, [step, {"p": p1 + 1.0}])
    env = _episode(task, fake)
    _place(env, start, [[-4.0, 0.0]], 0)
    _, rew, term, trunc, info = env.step(np.zeros((4, 2)))
    assert list(info["outcome"]) == [Outcome.COLLISION, Outcome.COLLISION, Outcome.CRASH,
                                     Outcome.COLLISION]
    assert term.all() and not trunc.any() and not env.active.any()
    frozen = env.p_pos.copy()
    _, rew, term, _, info = env.step(np.ones((4, 2)))  # all ended: nothing moves, nothing pays
    assert len(fake.frames) == 1 and len(fake.script) == 1  # the dynamics was not advanced
    np.testing.assert_array_equal(env.p_pos, frozen)
    assert not rew.any() and not term.any() and (info["outcome"] == Outcome.RUNNING).all()


def test_an_ended_environment_is_frozen_while_the_others_move():
    # environment 1 crashes on step 2 (auto_reset off); on step 3 the dynamics still moves it,
    # the episode keeps it where it ended, and environment 0 runs on into its timeout
    task = TaskConfig(n_pursuers=1, n_evaders=1, max_steps=3)
    fake = ScriptedDynamics(2, [{"p": [[[0.1, 0.0]], [[0.0, 0.1]]]},
                                {"p": [[[0.2, 0.0]], [[0.0, 0.2]]], "crashed": [False, True]},
                                {"p": [[[0.3, 0.0]], [[0.0, 0.3]]]}])
    env = _episode(task, fake)
    _place(env, [[[0.0, 0.0]]], [[[-4.0, 0.0]]], 0)
    env.step(np.zeros((2, 1)))
    _, _, term, trunc, info = env.step(np.zeros((2, 1)))
    assert list(info["outcome"]) == [Outcome.RUNNING, Outcome.CRASH] and list(term) == [False, True]
    assert list(env.active) == [True, False]
    _, rew, term, trunc, info = env.step(np.ones((2, 1)))
    assert list(info["outcome"]) == [Outcome.TIMEOUT, Outcome.RUNNING]
    assert list(trunc) == [True, False] and not term.any() and rew[1, 0] == 0.0
    np.testing.assert_array_equal(env.p_pos[:, 0], [[0.3, 0.0], [0.0, 0.2]])
    assert list(env.steps) == [3, 2] and list(env.p_turn[:, 0]) == [1.0, 0.0]
    assert fake.frames[2].active.tolist() == [True, False]  # the dynamics is told who runs


def test_observation_and_allocation_read_what_the_dynamics_perceives():
    # a dynamics that perceives the two evaders swapped: the observation is built from the
    # swapped positions, and policy1 (every pursuer on the target of least mean distance)
    # picks the one perceived near the pursuers, the truly far one
    task = TaskConfig(n_pursuers=2, n_evaders=2, allocation="policy1", reassign_every=1)
    truth, swapped = ScriptedDynamics(1, [{}]), ScriptedDynamics(1, [{}], swap=True)
    a, b = _episode(task, truth), _episode(task, swapped)
    for env in (a, b):
        _place(env, [[[-3.5, 0.0], [-3.0, 0.5]]], [[[-4.0, 0.0], [4.0, 0.0]]], [[0, 0]])
    expect = observe(task, b.p_pos, b.p_head, b.p_turn, b.e_pos[:, ::-1], b.assignment,
                     b._prev_p, b._prev_e, b._fresh)
    np.testing.assert_array_equal(b.observe(), expect)
    assert not np.array_equal(a.observe(), b.observe())
    a.step(np.zeros((1, 2)))  # a reassignment step (K = 1), no capture
    b.step(np.zeros((1, 2)))
    assert a.assignment.tolist() == [[0, 0]] and b.assignment.tolist() == [[1, 1]]


def test_reset_envs_restarts_one_2d_environment_as_a_fresh_single_run():
    task = TaskConfig(allocation="policy3-sample", policy3_samples=10)
    rng = np.random.default_rng(0)
    env = Pursuit2D(task, 2, seed=[1, 2], auto_reset=False)
    env.reset()
    for _ in range(5):
        env.step(rng.uniform(-1, 1, (2, 3)))
    before = env.p_pos[0].copy()
    obs = env.reset_envs([1], [99])
    single = Pursuit2D(task, 1, seed=[99], auto_reset=False)
    np.testing.assert_array_equal(obs[1], single.reset()[0])
    np.testing.assert_array_equal(env.p_pos[0], before)  # the other one goes on untouched
    assert env.steps.tolist() == [5, 0]
    for _ in range(10):
        a = rng.uniform(-1, 1, (2, 3))
        out, one = env.step(a), single.step(a[1:])
        np.testing.assert_array_equal(out[0][1], one[0][0])
        np.testing.assert_array_equal(out[1][1], one[1][0])
    with pytest.raises(ValueError, match="got 2 seeds for 1 environments"):
        env.reset_envs([0], [1, 2])


class CountingDynamics(Kinematics2D):
    """The 2D kinematics with a state of their own: how many steps each environment moved."""

    def __init__(self, task: TaskConfig, num_envs: int = 1) -> None:
        super().__init__(task, num_envs)
        self.moves = np.zeros(num_envs, dtype=np.int64)

    def state_dict(self, rows: slice | None = None) -> dict:
        return {"moves": self.moves[slice(None) if rows is None else rows].copy()}

    def load_state_dict(self, state: dict, rows: slice | None = None) -> None:
        self.moves[slice(None) if rows is None else rows] = state["moves"]

    def advance(self, frame: Frame, act: np.ndarray, target0: np.ndarray) -> Motion:
        self.moves += frame.active
        return super().advance(frame, act, target0)


def test_a_slice_of_the_episode_carries_its_dynamics_rows_and_a_stateless_one_is_refused():
    """Rows 1..3 of a 4-env episode, saved with their dynamics' own state and loaded into a
    2-env episode, step on as those rows do, counts included; dynamics without a state_dict
    cannot be saved (one line)."""
    task = TaskConfig(max_steps=9)
    big = PursuitEpisode(task, CountingDynamics(task, 4), seed=5)
    big.reset()
    rng = np.random.default_rng(1)
    for _ in range(4):
        big.step(rng.uniform(-1, 1, (4, task.n_pursuers)))
    big.dynamics.moves[:] = [3, 7, 11, 13]  # a state of its own, distinct per row
    small = PursuitEpisode(task, CountingDynamics(task, 2), seed=8)
    small.load_state_dict(big.state_dict(slice(1, 3)), slice(None))
    assert small.dynamics.moves.tolist() == [7, 11]
    for _ in range(12):  # through an auto-reset
        act = rng.uniform(-1, 1, (4, task.n_pursuers))
        ob, rb, *_ = big.step(act)
        os_, rs, *_ = small.step(act[1:3])
        np.testing.assert_array_equal(os_, ob[1:3])
        np.testing.assert_array_equal(rs, rb[1:3])
    assert small.dynamics.moves.tolist() == big.dynamics.moves[1:3].tolist()
    stateless = PursuitEpisode(task, ScriptedDynamics(1, []), seed=0)
    with pytest.raises(TypeError, match="ScriptedDynamics keeps no state_dict"):
        stateless.state_dict()
