"""One preallocated ring buffer of joint transitions (all pursuers of one environment step).

A transition holds (obs [n, obs_dim], action [n], reward [n], next_obs [n, obs_dim],
terminated). ``terminated`` is true for success and collision only: the critic target masks the
bootstrap there. A timeout is a truncation: it is stored with ``terminated = False`` and the
episode's last observation (the env's ``info["final_obs"]``) as next_obs, so the target
bootstraps from it. When full, the oldest transitions are overwritten.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch


class Batch(NamedTuple):
    """Sampled transitions: obs [B, n, d], act [B, n], rew [B, n], next_obs [B, n, d], term [B]."""

    obs: torch.Tensor
    act: torch.Tensor
    rew: torch.Tensor
    next_obs: torch.Tensor
    term: torch.Tensor


class ReplayBuffer:
    """Ring buffer of ``capacity`` joint transitions, stored as float32 torch tensors."""

    def __init__(self, capacity: int, n_agents: int, obs_dim: int, device: str = "cpu") -> None:
        if capacity < 1:
            raise ValueError(f"replay capacity={capacity} must be at least 1")
        self.capacity = capacity
        self.n_agents = n_agents
        self.obs_dim = obs_dim
        self.device = torch.device(device)
        f32 = {"dtype": torch.float32, "device": self.device}
        self.obs = torch.zeros(capacity, n_agents, obs_dim, **f32)
        self.act = torch.zeros(capacity, n_agents, **f32)
        self.rew = torch.zeros(capacity, n_agents, **f32)
        self.next_obs = torch.zeros(capacity, n_agents, obs_dim, **f32)
        self.term = torch.zeros(capacity, **f32)
        self.pos = 0  # next slot to write
        self.size = 0  # valid transitions
        self.added = 0  # transitions ever added

    @property
    def full(self) -> bool:
        return self.size == self.capacity

    def add(
        self,
        obs: np.ndarray,
        act: np.ndarray,
        rew: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Append B transitions (leading axis B), wrapping around the end of the ring."""
        b = len(obs)
        if b > self.capacity:  # keep only the newest `capacity`
            sl = slice(b - self.capacity, b)
            skipped = b - self.capacity  # written and overwritten at once: skip their slots
            self.added += skipped
            self.pos = (self.pos + skipped) % self.capacity
            obs, act, rew, next_obs, terminated = (
                obs[sl], act[sl], rew[sl], next_obs[sl], terminated[sl]
            )
            b = self.capacity
        idx = (self.pos + torch.arange(b)) % self.capacity
        idx = idx.to(self.device)
        for store, value in (
            (self.obs, obs), (self.act, act), (self.rew, rew),
            (self.next_obs, next_obs), (self.term, terminated),
        ):
            store[idx] = torch.as_tensor(np.asarray(value, dtype=np.float32), device=self.device)
        self.pos = (self.pos + b) % self.capacity
        self.size = min(self.size + b, self.capacity)
        self.added += b

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Batch:
        """``batch_size`` transitions drawn uniformly with replacement."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        idx = torch.randint(self.size, (batch_size,), generator=generator)
        idx = idx.to(self.device)
        return Batch(self.obs[idx], self.act[idx], self.rew[idx], self.next_obs[idx],
                     self.term[idx])

    _FIELDS = ("obs", "act", "rew", "next_obs", "term")

    def state_dict(self) -> dict:
        """Plain tensors and ints (``torch.load(weights_only=True)`` safe) of the filled slots
        only: each tensor is a copy of its first ``size`` rows (a slice would be saved with the
        whole preallocated storage behind it)."""
        n = self.size
        return {
            "capacity": self.capacity, "pos": self.pos, "size": n, "added": self.added,
            **{name: getattr(self, name)[:n].detach().to("cpu", copy=True).contiguous()
               for name in self._FIELDS},
        }

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"replay capacity {state['capacity']} in the checkpoint, {self.capacity} expected"
            )
        n = int(state["size"])
        for name in self._FIELDS:
            store = getattr(self, name)
            if tuple(state[name].shape) != (n, *store.shape[1:]):
                raise ValueError(f"replay {name} of shape {tuple(state[name].shape)} in the "
                                 f"checkpoint, {(n, *store.shape[1:])} expected")
            store[:n] = state[name].to(self.device)
            store[n:] = 0.0
        self.pos, self.size, self.added = int(state["pos"]), n, int(state["added"])
