"""StackedMLP.frozen: the forward pass with the weights picked once, bit for bit the forward."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.training.evaluate import actor_policy
from mamtp.training.networks import StackedMLP


@settings(max_examples=30, deadline=None)
@given(groups=st.integers(1, 4), rows=st.integers(1, 9), seed=st.integers(0, 2**16),
       skip=st.booleans(), leader=st.booleans(), tanh=st.booleans())
def test_frozen_equals_forward_bit_for_bit(groups, rows, seed, skip, leader, tanh):
    gen = torch.Generator().manual_seed(seed)
    net = StackedMLP(groups, [6, 16, 16, 1], out_tanh=tanh, generator=gen,
                     skip=(2, 2.0, 4, 5.0) if skip else None)
    index = int(seed % groups) if leader else None
    x = torch.randn(1 if leader else groups, rows, 6, generator=gen)
    with torch.no_grad():
        assert torch.equal(net.frozen(index)(x), net(x, index=index))


def test_frozen_weights_follow_in_place_updates_and_policies_match_forward():
    """An optimiser step and a soft update after ``frozen`` show in it; an actor_policy gives
    the forward pass's actions exactly (per-pursuer actors and a DAO leader)."""
    gen = torch.Generator().manual_seed(0)
    net = StackedMLP(3, [5, 8, 1], out_tanh=True, generator=gen)
    frozen = net.frozen()
    x = torch.randn(3, 4, 5, generator=gen)
    torch.optim.SGD(net.parameters(), lr=0.5).zero_grad()
    net(x).sum().backward()
    torch.optim.SGD(net.parameters(), lr=0.5).step()
    net.soft_update_from(StackedMLP(3, [5, 8, 1], out_tanh=True, generator=gen), 0.3)
    with torch.no_grad():
        assert torch.equal(frozen(x), net(x))
    obs = np.random.default_rng(1).standard_normal((2, 3, 5))
    o = torch.as_tensor(obs, dtype=torch.float32)
    with torch.no_grad():
        own = net(o.transpose(0, 1))[..., 0].T.numpy().astype(np.float64)
        led = net(o.reshape(1, 6, 5), index=1).reshape(2, 3).numpy().astype(np.float64)
    assert np.array_equal(actor_policy(net, None)(obs), own)
    assert np.array_equal(actor_policy(net, 1)(obs), led)
