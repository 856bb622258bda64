"""Trained policies as deterministic callables ``obs [B, n, obs_dim] -> actions [B, n]``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from mamtp_mj.task import TaskConfig
from training.checkpoint import CheckpointError, load_checked
from training.networks import StackedMLP

Policy = Callable[[np.ndarray], np.ndarray]


def shipped_policy_path() -> Path:
    """The shipped 3v3 POLICY3 + DAO-MATD3 policy (``training/shipped/policy.pt``)."""
    return Path(__file__).resolve().parent / "shipped" / "policy.pt"


def actor_policy(actor: StackedMLP, leader: int | None) -> Policy:
    """Policy of stacked actors: each pursuer its own actor, or actor ``leader`` for all (DAO)."""
    n, obs_dim = actor.groups, actor.sizes[0]
    device = actor.weights[0].device

    @torch.no_grad()
    def policy(obs: np.ndarray) -> np.ndarray:
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=device)
        if o.dim() != 3 or o.shape[2] != obs_dim:
            raise ValueError(f"observations of shape {tuple(o.shape)}; expected [B, n, {obs_dim}]")
        b, k = o.shape[0], o.shape[1]
        if leader is None:
            if k != n:
                raise ValueError(f"{k} pursuers observed; this policy has {n} actors")
            a = actor(o.transpose(0, 1))[..., 0].T
        else:
            a = actor(o.reshape(1, b * k, obs_dim), index=leader).reshape(b, k)
        return a.cpu().numpy().astype(np.float64)

    return policy


def load_policy(checkpoint_path: str | Path | None, task: TaskConfig) -> Policy:
    """The deterministic policy of a checkpoint (``policy.pt`` or a run's ``checkpoint.pt``;
    None: the shipped one) for ``task``. One-line ``ValueError`` for a missing, truncated or
    foreign file and for a task whose observation the policy does not fit."""
    path = shipped_policy_path() if checkpoint_path is None else Path(checkpoint_path)
    data = load_checked(path)
    try:
        n, obs_dim = int(data["n_agents"]), int(data["obs_dim"])
        hidden = [int(h) for h in data["hidden"]]
        leader = int(data["leader"])
        skip = [float(v) for v in data.get("actor_skip") or []]
        bound = float(data.get("actor_residual_bound", 0.0))
        actor = StackedMLP(n, [obs_dim, *hidden, 1], out_tanh=True, skip=skip,
                           residual_bound=bound)
        actor.load_state_dict(data["actor"])
        # the checkpoint's own task decides what fits: two setups can share an observation
        # length (3 pursuers with the rate entries and 4 without both observe 14 values)
        trained = data.get("task") if isinstance(data.get("task"), dict) else {}
        rates = bool(trained.get("observe_rates", False))  # files older than the option: none
        team = int(trained.get("n_pursuers", n if leader < 0 else task.n_pursuers))
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(path)!r} is incomplete or damaged ({exc!s:.80})")\
            from None
    if rates != task.observe_rates:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained with observe_rates={str(rates).lower()}; the "
            f"task has observe_rates={str(task.observe_rates).lower()}: use the checkpoint's own "
            "task (leave out --task) or set observe_rates to match")
    if obs_dim != task.obs_dim or team != task.n_pursuers:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained for {team} pursuers (observation of {obs_dim} "
            f"values); the task has n_pursuers={task.n_pursuers} (observation of {task.obs_dim})"
        )
    if leader < 0 and n != task.n_pursuers:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has {n} actors; the task has n_pursuers={task.n_pursuers}"
        )
    actor.eval()
    return actor_policy(actor, leader if leader >= 0 else None)


def checkpoint_info(checkpoint_path: str | Path | None) -> dict:
    """The JSON-able metadata of a checkpoint (task, train config, episode, leader)."""
    path = shipped_policy_path() if checkpoint_path is None else Path(checkpoint_path)
    data = load_checked(path)
    keys = ("kind", "n_agents", "obs_dim", "hidden", "leader", "episode", "env_steps", "seed",
            "algo", "task")
    return {k: data[k] for k in keys if k in data}
