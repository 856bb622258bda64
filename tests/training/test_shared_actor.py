"""``shared_actor`` (beyond the paper): one actor's parameters flown by every pursuer."""

from __future__ import annotations

import copy

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from learner_batches import random_batch, step_alone_and_stacked

from training.config import TrainConfig, TrainConfigError
from training.matd3 import MATD3, StackedMATD3
from training.networks import StackedMLP


@settings(max_examples=25, deadline=None)
@given(blocks=st.integers(1, 3), block=st.integers(1, 4), seed=st.integers(0, 1000))
def test_summed_block_gradients_are_each_blocks_sum(blocks: int, block: int, seed: int) -> None:
    gen = torch.Generator().manual_seed(seed)
    net = StackedMLP(blocks * block, [5, 7, 1], generator=gen)
    net(torch.randn(blocks * block, 9, 5, generator=gen)).pow(2).sum().backward()
    before = [p.grad.clone() for p in net.parameters()]
    net.sum_grads_within_blocks_(block)
    for p, g in zip(net.parameters(), before, strict=True):
        want = g.view(blocks, block, *g.shape[1:]).sum(1, keepdim=True)
        assert torch.allclose(p.grad.view(blocks, block, *g.shape[1:]), want.expand_as(
            p.grad.view(blocks, block, *g.shape[1:])), atol=1e-6)


def test_equal_copies_stepped_on_summed_gradients_are_one_shared_network() -> None:
    """The oracle: one network (G = 1) fed every agent's inputs, trained on the sum of the
    agents' losses with Adam, against n equal copies with summed gradients."""
    n, gen = 3, torch.Generator().manual_seed(0)
    shared = StackedMLP(1, [4, 8, 1], out_tanh=True, generator=gen)
    copies = StackedMLP(n, [4, 8, 1], out_tanh=True, generator=gen)
    with torch.no_grad():
        for mine, theirs in zip(copies.parameters(), shared.parameters(), strict=True):
            mine.copy_(theirs.expand_as(mine))
    opt_s, opt_c = (torch.optim.Adam(m.parameters(), lr=1e-2) for m in (shared, copies))
    weights = torch.tensor([1.0, -2.0, 0.5])[:, None]  # each agent's own loss
    for _ in range(10):
        x = torch.randn(n, 16, 4, generator=gen)
        opt_s.zero_grad()
        (shared(x.reshape(1, -1, 4))[0, :, 0].reshape(n, 16) * weights).mean(1).sum().backward()
        opt_s.step()
        opt_c.zero_grad()
        (copies(x)[..., 0] * weights).mean(1).sum().backward()
        copies.sum_grads_within_blocks_(n)
        opt_c.step()
    for mine, theirs in zip(copies.parameters(), shared.parameters(), strict=True):
        assert torch.allclose(mine, theirs.expand_as(mine), atol=1e-5)


def _all_copies_equal(net: StackedMLP) -> bool:
    return all(bool((p == p[:1]).all()) for p in net.parameters())


@pytest.mark.parametrize("shared", [True, False])
def test_a_shared_actor_stays_one_actor_through_learning(shared: bool) -> None:
    n, d = 3, 6
    cfg = TrainConfig(algo="matd3", hidden=(16,), batch_size=32, policy_delay=1,
                      shared_actor=shared)
    agent, gen = MATD3(n, d, cfg, seed=1), torch.Generator().manual_seed(0)
    for _ in range(6):
        agent.update(random_batch(gen, 32, n, d, reward_std=1.0))
    assert _all_copies_equal(agent.actor) == shared
    assert _all_copies_equal(agent.actor_target) == shared
    assert not _all_copies_equal(agent.critic)  # the critics stay per pursuer


def test_stacked_learners_share_within_each_learner_only() -> None:
    n, d, k = 3, 6, 2
    cfg = TrainConfig(algo="matd3", hidden=(16,), batch_size=32, policy_delay=1, shared_actor=True)
    alone = [MATD3(n, d, cfg, seed=s) for s in range(k)]
    stack, gen = StackedMATD3([copy.deepcopy(a) for a in alone]), torch.Generator().manual_seed(0)
    step_alone_and_stacked(alone, stack, gen, steps=4, b=32, reward_std=1.0)
    for j in range(k):
        mine, theirs = alone[j].actor.state_dict(), stack.sync(j).actor.state_dict()
        assert all(torch.equal(mine[key], theirs[key]) for key in mine)
    assert not torch.equal(alone[0].actor.weights[0], alone[1].actor.weights[0])


def test_shared_actor_is_refused_for_dao_in_one_line() -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(algo="dao-matd3", shared_actor=True)
    assert "shared_actor=True" in str(err.value) and "matd3" in str(err.value)
    assert "\n" not in str(err.value)
