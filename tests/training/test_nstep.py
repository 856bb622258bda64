"""n-step transitions (``n_step``, beyond the paper): the window against a per-episode oracle,
one-step windows as the plain transitions, the critic target's discount, whole runs."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from mamtp_mj.task import TaskConfig
from training.config import TrainConfig, TrainConfigError
from training.matd3 import td_target
from training.replay import NStepWindow

AGENTS, DIM = 2, 3


def _steps(ends: list[list[int]], length: int, seed: int) -> list[tuple[np.ndarray, ...]]:
    """``length`` vector steps of len(ends) envs; ``ends[e][t]``: 0 runs on, 1 terminates,
    2 truncates at step t. obs encodes (env, step); rewards are random."""
    rng = np.random.default_rng(seed)
    b = len(ends)
    out = []
    for t in range(length):
        code = np.array([[e, t, 0.0] for e in range(b)])[:, None].repeat(AGENTS, 1)
        flags = np.array([ends[e][t] for e in range(b)])
        out.append((code, rng.uniform(-1, 1, (b, AGENTS)), rng.normal(size=(b, AGENTS)),
                    code + [0.0, 0.0, 1.0], flags == 1, flags == 2))
    return out


def _oracle(steps: list[tuple[np.ndarray, ...]], env: int, n: int, gamma: float) -> dict:
    """(env, step) -> (reward sum, step of next_obs, term) of every transition one env emits:
    episode by episode, each step with m = min(n, steps to the episode's end)."""
    out, start = {}, 0
    for t, (*_, term, trunc) in enumerate(steps):
        if not (term[env] or trunc[env]):
            continue
        for s in range(start, t + 1):
            m = min(n, t + 1 - s)
            rew = sum(gamma**k * steps[s + k][2][env] for k in range(m))
            last = s + m - 1
            mask = 1.0 if (term[env] and last == t) else 1.0 - gamma ** (m - 1)
            out[(env, s)] = (rew, last, mask)
        start = t + 1
    for s in range(start, len(steps) - n + 1):  # the unfinished episode: full windows only
        rew = sum(gamma**k * steps[s + k][2][env] for k in range(n))
        out[(env, s)] = (rew, s + n - 1, 1.0 - gamma ** (n - 1))
    return out


@settings(max_examples=60, deadline=None)
@given(n=st.integers(1, 5), gamma=st.floats(0.5, 0.99), seed=st.integers(0, 10_000),
       ends=st.lists(st.lists(st.sampled_from([0, 0, 0, 1, 2]), min_size=12, max_size=12),
                     min_size=1, max_size=4))
def test_the_window_emits_every_episodes_n_step_transitions_once(
        n: int, gamma: float, seed: int, ends: list[list[int]]) -> None:
    steps = _steps(ends, 12, seed)
    window = NStepWindow(n, gamma, len(ends), AGENTS, DIM)
    got = {}
    for step in steps:
        obs, act, rew, nxt, mask = window.push(*step)
        for k in range(len(obs)):
            env, t = int(obs[k, 0, 0]), int(obs[k, 0, 1])
            assert (env, t) not in got
            assert np.array_equal(act[k], steps[t][1][env])
            assert int(nxt[k, 0, 0]) == env and nxt[k, 0, 2] == 1.0
            got[(env, t)] = (rew[k], int(nxt[k, 0, 1]), float(mask[k]))
    expected = {}
    for env in range(len(ends)):
        expected |= _oracle(steps, env, n, gamma)
    assert set(got) == set(expected)
    for key, (rew, last, mask) in expected.items():
        np.testing.assert_allclose(got[key][0], rew, rtol=1e-12, atol=1e-12)
        assert got[key][1] == last
        assert got[key][2] == pytest.approx(mask, abs=1e-12)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000),
       ends=st.lists(st.lists(st.sampled_from([0, 0, 1, 2]), min_size=6, max_size=6),
                     min_size=1, max_size=5))
def test_a_one_step_window_passes_each_step_through_unchanged(seed: int,
                                                              ends: list[list[int]]) -> None:
    window = NStepWindow(1, 0.95, len(ends), AGENTS, DIM)
    for obs, act, rew, nxt, term, trunc in _steps(ends, 6, seed):
        obs32, act32, rew32 = (x.astype(np.float32) for x in (obs, act, rew))
        out = window.push(obs32, act32, rew32, nxt, term, trunc)
        for got, given_ in zip(out, (obs32, act32, rew32, nxt, term.astype(float)), strict=True):
            assert np.array_equal(np.asarray(got, dtype=np.float32),
                                  np.asarray(given_, dtype=np.float32))


@pytest.mark.parametrize(("m", "terminated"), [(1, False), (2, False), (3, False), (3, True)])
def test_the_targets_bootstrap_is_discounted_by_gamma_to_the_m(m: int, terminated: bool) -> None:
    gamma = 0.9
    mask = 1.0 if terminated else 1.0 - gamma ** (m - 1)
    y = td_target(torch.tensor([2.0]), torch.tensor([mask]), torch.tensor([10.0]),
                  torch.tensor([12.0]), gamma)
    expected = 2.0 + (0.0 if terminated else gamma**m * 10.0)
    assert float(y) == pytest.approx(expected, rel=1e-6)


def test_n_step_below_1_is_refused_in_one_line() -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(n_step=0)
    assert "n_step" in str(err.value) and "\n" not in str(err.value)


def test_a_run_stores_n_step_sums_in_its_replay(tmp_path: Path) -> None:
    from training.run import collect, open_run, training_env_fn

    task = TaskConfig(n_pursuers=2, n_evaders=2)
    cfg = TrainConfig(episodes=4, num_envs=4, warmup_steps=10_000, batch_size=8, n_step=3)
    run = open_run((task, cfg), tmp_path / "run", 0, None, None, None, None)
    env = training_env_fn(cfg)(task, cfg.num_envs, 5)
    obs = env.reset()
    for _ in range(40):
        obs = collect(run, env, obs)
    buf = run.state.buffer
    assert 0 < buf.size <= 40 * cfg.num_envs
    masks = buf.term[: buf.size].numpy()
    allowed = np.array([0.0, 1 - 0.95, 1 - 0.95**2, 1.0], np.float32)  # m = 1, 2, 3; terminated
    assert np.isclose(masks[:, None], allowed[None], atol=1e-7).any(1).all()
    assert np.isclose(masks, allowed[2], atol=1e-7).sum() >= 37 * cfg.num_envs - 8  # full windows
