"""``actor_others`` (beyond the paper): the other pursuers' actions in MATD3's actor step."""

from __future__ import annotations

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from learner_batches import random_batch

from training.config import TrainConfig, TrainConfigError
from training.matd3 import MATD3

CFG = TrainConfig(algo="matd3", hidden=(16, 8), batch_size=32, policy_delay=1, tau=0.1)


def _params(agent: MATD3) -> list[torch.Tensor]:
    return [p.detach().clone() for p in agent.actor.parameters()]


@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 4), seed=st.integers(0, 1000))
def test_current_equals_batch_where_the_batch_holds_the_actors_actions(n: int, seed: int
                                                                       ) -> None:
    """The oracle: replayed actions that are the current actors' own actions make both
    settings the same update, bit for bit."""
    d, gen = 6, torch.Generator().manual_seed(seed)
    batch = random_batch(gen, 32, n, d)
    a = MATD3(n, d, CFG, seed=seed)
    with torch.no_grad():
        batch = batch._replace(act=a.actor(batch.obs.transpose(0, 1))[..., 0].T)
    b = MATD3(n, d, CFG.replace(actor_others="current"), seed=seed)
    noise = a.smoothing_noise(32)
    assert a.update(batch, noise) == b.update(batch, noise)
    for x, y in zip(_params(a), _params(b), strict=True):
        assert torch.equal(x, y)


def test_current_ignores_the_other_pursuers_replayed_actions_in_the_actor_step() -> None:
    """With "current", the other pursuers' replayed actions reach the actors only through the
    critic step; with "batch" (the paper's) they enter the actor step too."""
    n, d, gen = 3, 6, torch.Generator().manual_seed(0)
    batch = random_batch(gen, 32, n, d)
    other = batch._replace(act=batch.act.flip(0))  # the same actions, other rows
    moved = {}
    for mode in ("batch", "current"):
        cfg = CFG.replace(actor_others=mode, critic_lr=1e-12)  # the critic barely moves
        a, b = MATD3(n, d, cfg, seed=3), MATD3(n, d, cfg, seed=3)
        noise = a.smoothing_noise(32)
        a.update(batch, noise)
        b.update(other, noise)
        moved[mode] = max((x - y).abs().max().item()
                          for x, y in zip(_params(a), _params(b), strict=True))
    assert moved["current"] < 1e-6 < 1e-4 < moved["batch"]


def test_actor_others_is_refused_for_dao_and_for_unknown_values_in_one_line() -> None:
    with pytest.raises(TrainConfigError) as err:
        TrainConfig(algo="dao-matd3", actor_others="current")
    assert "actor_others='current'" in str(err.value) and "matd3" in str(err.value)
    assert "\n" not in str(err.value)
    with pytest.raises(TrainConfigError, match="actor_others"):
        TrainConfig(algo="matd3", actor_others="mean")
    assert TrainConfig().actor_others == "batch"  # the paper's MATD3 by default
