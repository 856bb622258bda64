"""The training environments' state round trip (exact resume): a PursuitEpisode's state_dict,
loaded into a fresh episode of the same task and dynamics, gives the same next steps, bit for
bit, for random actions; a slice of the environments travels on its own (seeds side by side)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.training.checkpoint import from_saved, to_saved
from mamtp.training.config import TrainConfig
from mamtp.training.environment import training_env

from mamtp_mj.task import TaskConfig

TASK = TaskConfig(max_steps=12)  # short episodes: auto-resets within the steps compared
CONFIG = TrainConfig()  # the paper's 2D kinematics


def _steps(env, rng: np.random.Generator, count: int) -> list:
    out = []
    for _ in range(count):
        act = rng.uniform(-1.5, 1.5, (env.num_envs, env.n))  # beyond [-1, 1]: clipped
        out.append(env.step(act))
    return out


def _assert_same(a: list, b: list) -> None:
    for (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) in zip(a, b, strict=True):
        for x, y in ((oa, ob), (ra, rb), (ta, tb), (ua, ub)):
            np.testing.assert_array_equal(x, y)
        assert ia.keys() == ib.keys()
        for key in ia:
            np.testing.assert_array_equal(ia[key], ib[key])


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), before=st.integers(0, 30), after=st.integers(1, 20),
       num_envs=st.integers(1, 4))
def test_saved_state_continues_bit_for_bit(seed: int, before: int, after: int,
                                           num_envs: int) -> None:
    env = training_env(CONFIG, TASK, num_envs, seed)
    env.reset()
    rng = np.random.default_rng(seed)
    _steps(env, rng, before)
    # through a checkpoint file's form: tensors and strings only (weights_only)
    saved = from_saved(to_saved(env.state_dict()))
    fresh = training_env(CONFIG, TASK, num_envs, seed + 1)  # other streams until loaded
    fresh.reset()
    fresh.load_state_dict(saved)
    np.testing.assert_array_equal(fresh.observe(), env.observe())
    state = rng.bit_generator.state
    expected = _steps(env, rng, after)
    rng.bit_generator.state = state
    _assert_same(_steps(fresh, rng, after), expected)


def test_a_slice_loads_into_a_smaller_batch() -> None:
    """Rows 2..4 of a 6-env batch saved and loaded as a 2-env batch step as those rows do."""
    big = training_env(CONFIG, TASK, 6, 3)
    big.reset()
    rng = np.random.default_rng(0)
    _steps(big, rng, 7)
    small = training_env(CONFIG, TASK, 2, 99)
    small.load_state_dict(from_saved(to_saved(big.state_dict(slice(2, 4)))))
    for _ in range(15):
        act = rng.uniform(-1, 1, (6, TASK.n_pursuers))
        ob, rb, *_ = big.step(act)
        os_, rs, *_ = small.step(act[2:4])
        np.testing.assert_array_equal(os_, ob[2:4])
        np.testing.assert_array_equal(rs, rb[2:4])


def test_saved_form_is_weights_only(tmp_path) -> None:
    env = training_env(CONFIG, TASK, 3, 1)
    env.reset()
    torch.save(to_saved(env.state_dict()), tmp_path / "s.pt")
    loaded = torch.load(tmp_path / "s.pt", weights_only=True)
    env2 = training_env(CONFIG, TASK, 3, 2)
    env2.load_state_dict(from_saved(loaded))
    np.testing.assert_array_equal(env2.observe(), env.observe())


def test_a_wrong_shape_is_refused() -> None:
    env = training_env(CONFIG, TASK, 3, 1)
    env.reset()
    state = env.state_dict()
    with pytest.raises(ValueError, match="has shape"):
        training_env(CONFIG, TASK, 2, 1).load_state_dict(state)
