"""The encircle prior (training/priors.py, beyond the paper): an untrained actor flies the scripted
encircle pursuer; a trained one stays within residual_bound of it in pre-activation; policy
files carry the prior; the stacked update with it equals K separate learners; bad configs."""

from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.training.checkpoint import policy_payload, read_policy, save_atomic
from mamtp.training.config import TrainConfig, TrainConfigError
from mamtp.training.matd3 import MATD3, StackedMATD3
from mamtp.training.priors import PRIOR_CLIP, actor_prior, prior_from_file
from mamtp.training.replay import Batch

from mamtp.bench.loop_matd3 import LoopMATD3
from mamtp_mj.evaluation.scripted import encircle_policy
from mamtp_mj.task import TaskConfig

TASK = TaskConfig(observe_rates=True, relative_speed=1.2, allocation="focus")
CFG = TrainConfig(hidden=(16,), batch_size=32, encircle_prior=True, residual_bound=0.5)


def _obs(seed: int, b: int = 6) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-1, 1, (b, TASK.n_pursuers, TASK.obs_dim)
                                               ).astype(np.float32)


def _agent(seed: int = 0, cfg: TrainConfig = CFG) -> MATD3:
    return MATD3(TASK.n_pursuers, TASK.obs_dim, cfg, seed=seed, actor_prior=actor_prior(True, TASK))


def _batch(gen: torch.Generator, b: int) -> Batch:
    n, d = TASK.n_pursuers, TASK.obs_dim
    obs = torch.rand(b, n, d, generator=gen) * 2 - 1
    return Batch(obs, torch.rand(b, n, generator=gen) * 2 - 1, torch.randn(b, n, generator=gen),
                 torch.rand(b, n, d, generator=gen) * 2 - 1, (torch.rand(b, generator=gen) < 0.3).float())


def test_an_untrained_actor_is_the_scripted_encircle_pursuer() -> None:
    obs = _obs(0)
    expected = np.clip(encircle_policy(TASK)(obs), -PRIOR_CLIP, PRIOR_CLIP)
    np.testing.assert_allclose(_agent().act(obs), expected, atol=1e-6)
    np.testing.assert_allclose(_agent().act(obs, leader=1), expected, atol=1e-6)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), scale=st.floats(0.1, 50.0))
def test_any_weights_stay_within_the_residual_bound_of_the_prior(seed: int, scale: float) -> None:
    agent = _agent(seed)
    with torch.no_grad():  # arbitrary (large) output weights
        gen = torch.Generator().manual_seed(seed)
        agent.actor.weights[-1].copy_(torch.randn(agent.actor.weights[-1].shape, generator=gen) * scale)
    obs = _obs(seed)
    prior = np.arctanh(np.clip(encircle_policy(TASK)(obs), -PRIOR_CLIP, PRIOR_CLIP))
    pre = np.arctanh(np.clip(agent.act(obs).astype(np.float64), -1 + 1e-7, 1 - 1e-7))
    assert np.all(np.abs(pre - prior) <= CFG.residual_bound + 1e-3)


def test_a_policy_file_rebuilds_the_prior_from_its_task(tmp_path: Path) -> None:
    agent = _agent(3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(4):
        agent.update(_batch(gen, 32))
    path = tmp_path / "policy.pt"
    save_atomic(policy_payload(agent, CFG, TASK, None, 10, 100, 3), path)
    assert torch.load(path, weights_only=True)["actor_prior"] == "encircle"
    policy = read_policy(path)
    obs = torch.as_tensor(_obs(5)).transpose(0, 1)
    with torch.no_grad():
        torch.testing.assert_close(policy.actor(obs), agent.actor(obs))
    assert prior_from_file("", {}) is None
    with pytest.raises(ValueError, match="unknown"):
        prior_from_file("spiral", TASK.to_dict())


def test_batched_update_with_the_prior_equals_the_per_agent_loop() -> None:
    batched = _agent(4)
    loop = LoopMATD3(batched)
    gen = torch.Generator().manual_seed(1)
    for _ in range(4):
        batch, noise = _batch(gen, 32), batched.smoothing_noise(32)
        a, b = batched.update(batch, noise), loop.update(batch, noise)
        for key in a:
            assert a[key] == pytest.approx(b[key], rel=1e-5, abs=1e-5)


def test_stacked_learners_with_the_prior_equal_separate_ones() -> None:
    alone = [_agent(s) for s in range(2)]
    side = [copy.deepcopy(a) for a in alone]
    stack = StackedMATD3(side)
    gen = torch.Generator().manual_seed(2)
    for _ in range(3):
        batches = [_batch(gen, 32) for _ in alone]
        noises = [a.smoothing_noise(32) for a in alone]
        for agent, batch, noise in zip(alone, batches, noises, strict=True):
            agent.update(batch, noise)
        stack.update(batches, noises)
    obs = _obs(7)
    for k, agent in enumerate(alone):
        np.testing.assert_allclose(stack.sync(k).act(obs), agent.act(obs), atol=1e-6)


@pytest.mark.parametrize(("changes", "needle"), [
    ({"encircle_prior": True, "pn_prior": True}, "encircle_prior"),
    ({"residual_bound": 0.5}, "encircle_prior"),
])
def test_bad_prior_configs_are_refused_in_one_line(changes: dict, needle: str) -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(**changes)
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_the_prior_needs_the_rates() -> None:
    with pytest.raises(TrainConfigError, match="observe_rates"):
        TrainConfig(encircle_prior=True).resolved(TaskConfig())
