"""Replay ring buffer and the critic target: wrap-around, truncation bootstraps, termination not."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from mamtp.training.config import TrainConfig
from mamtp.training.matd3 import MATD3, td_target
from mamtp.training.replay import Batch, ReplayBuffer
from mamtp.training.run import store_transitions


def _chunk(start: int, b: int, n: int = 2, d: int = 3):
    """b transitions whose every entry encodes its global index."""
    k = np.arange(start, start + b, dtype=np.float32)
    obs = np.broadcast_to(k[:, None, None], (b, n, d)).copy()
    return obs, k[:, None].repeat(n, 1), -k[:, None].repeat(n, 1), obs + 0.5, (k % 2 == 0)


@settings(max_examples=40, deadline=None)
@given(capacity=st.integers(1, 9), chunks=st.lists(st.integers(1, 12), min_size=1, max_size=6))
def test_ring_keeps_the_newest_transitions_in_slot_order(capacity: int, chunks: list[int]) -> None:
    buf = ReplayBuffer(capacity, n_agents=2, obs_dim=3)
    total = 0
    for b in chunks:
        buf.add(*_chunk(total, b))
        total += b
    assert buf.size == min(total, capacity)
    assert buf.added == total
    assert buf.pos == total % capacity
    kept = set(range(max(0, total - capacity), total))
    stored = {int(x) for x in buf.act[: buf.size, 0].tolist()}
    assert stored == kept
    for slot in range(buf.size):  # transition k lives in slot k % capacity, all fields together
        k = int(buf.act[slot, 0])
        assert k % capacity == slot
        assert float(buf.rew[slot, 1]) == -k
        assert float(buf.obs[slot, 1, 2]) == k
        assert float(buf.next_obs[slot, 0, 0]) == k + 0.5
        assert float(buf.term[slot]) == float(k % 2 == 0)


def test_ring_wraps_by_hand() -> None:
    buf = ReplayBuffer(4, n_agents=2, obs_dim=3)
    buf.add(*_chunk(0, 3))
    buf.add(*_chunk(3, 3))  # 3 -> slot 3, 4 -> slot 0, 5 -> slot 1
    assert buf.full and buf.pos == 2
    assert buf.act[:, 0].tolist() == [4.0, 5.0, 2.0, 3.0]


def test_state_dict_round_trip() -> None:
    buf = ReplayBuffer(5, 2, 3)
    buf.add(*_chunk(0, 7))
    other = ReplayBuffer(5, 2, 3)
    other.load_state_dict(buf.state_dict())
    assert (other.pos, other.size, other.added) == (buf.pos, buf.size, buf.added)
    assert torch.equal(other.obs, buf.obs) and torch.equal(other.term, buf.term)
    with pytest.raises(ValueError, match="capacity"):
        ReplayBuffer(6, 2, 3).load_state_dict(buf.state_dict())


def test_sample_is_reproducible_and_from_valid_slots() -> None:
    buf = ReplayBuffer(100, 2, 3)
    buf.add(*_chunk(0, 10))
    a = buf.sample(64, torch.Generator().manual_seed(3))
    b = buf.sample(64, torch.Generator().manual_seed(3))
    assert torch.equal(a.act, b.act)
    assert a.act.max() <= 9 and a.act.min() >= 0


def test_td_target_masks_termination_only() -> None:
    rew = torch.tensor([1.0, 2.0])
    term = torch.tensor([1.0, 0.0])
    y = td_target(rew, term, torch.tensor([10.0, 10.0]), torch.tensor([4.0, 20.0]), gamma=0.5)
    assert y.tolist() == [1.0, 2.0 + 0.5 * 10.0]


def test_collected_truncation_bootstraps_and_termination_does_not() -> None:
    """Three envs end differently in one step; the stored transitions and the critic targets
    of the agent (target critics made constant: Q'_1 = 7, Q'_2 = 5) are computed by hand."""
    n, d = 2, 4
    cfg = TrainConfig(hidden=(8,), gamma=0.9, batch_size=3, replay_size=8)
    agent = MATD3(n, d, cfg, seed=0)
    with torch.no_grad():
        for w in agent.critic_target.weights:
            w.zero_()
        for b in agent.critic_target.biases:
            b.zero_()
        agent.critic_target.biases[-1][:n] = 7.0
        agent.critic_target.biases[-1][n:] = 5.0
    obs = np.zeros((3, n, d), np.float32)
    final = np.full((3, n, d), 9.0, np.float32)  # the ended episodes' last observations
    terminated = np.array([False, True, False])  # env 0 runs on, 1 terminates, 2 times out
    rew = np.array([[1.0, 2.0], [3.0, 4.0], [5.0, 6.0]], np.float32)
    buf = ReplayBuffer(8, n, d)  # env 2's timeout is a truncation: not terminated
    store_transitions(buf, obs, np.zeros((3, n), np.float32), rew, terminated,
                      {"final_obs": final})
    assert buf.term[:3].tolist() == [0.0, 1.0, 0.0]
    assert torch.equal(buf.next_obs[:3], torch.from_numpy(final))
    batch = Batch(buf.obs[:3], buf.act[:3], buf.rew[:3], buf.next_obs[:3], buf.term[:3])
    y = agent.target(batch, torch.zeros(3, n))  # [n, B]
    expected = [[1 + 0.9 * 5, 3.0, 5 + 0.9 * 5], [2 + 0.9 * 5, 4.0, 6 + 0.9 * 5]]
    assert torch.allclose(y, torch.tensor(expected))
