"""Trained policies as deterministic callables ``obs [B, n, obs_dim] -> actions [B, n]``."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from mamtp.training.checkpoint import CheckpointError, read_policy
from mamtp.training.checkpoint import checkpoint_info as read_checkpoint_info
from mamtp.training.networks import StackedMLP

from mamtp_mj.task import TaskConfig

Policy = Callable[[np.ndarray], np.ndarray]


SHIPPED_DIR = Path(__file__).resolve().parent / "shipped"
# the shipped policies by name (``--checkpoint NAME``): the default 3v3 policy, and the
# fast-evader policy (beyond the paper, docs/fast_evaders.md)
SHIPPED_POLICIES = {"default": SHIPPED_DIR / "policy.pt", "fast": SHIPPED_DIR / "fast" / "policy.pt"}


def shipped_policy_path(name: str = "default") -> Path:
    """A shipped policy file by name (:data:`SHIPPED_POLICIES`; "default": the 3v3 POLICY3 +
    DAO-MATD3 policy, ``training/shipped/policy.pt``)."""
    return SHIPPED_POLICIES[name]


def checkpoint_path(checkpoint: str | None) -> Path:
    """What ``--checkpoint`` names: a shipped policy's name (none: "default"), else a path
    (a local folder called like a shipped policy is reached as ``./NAME``)."""
    if checkpoint is None or checkpoint in SHIPPED_POLICIES:
        return shipped_policy_path(checkpoint or "default")
    return Path(checkpoint)


def actor_policy(actor: StackedMLP, leader: int | None) -> Policy:
    """Policy of stacked actors: each pursuer its own actor, or actor ``leader`` for all (DAO)."""
    n, obs_dim = actor.groups, actor.sizes[0]
    device = actor.weights[0].device
    forward = actor.frozen(leader)  # the weights picked once: most of a small call's cost

    @torch.no_grad()
    def policy(obs: np.ndarray) -> np.ndarray:
        o = torch.as_tensor(np.asarray(obs), dtype=torch.float32, device=device)
        if o.dim() != 3 or o.shape[2] != obs_dim:
            raise ValueError(f"observations of shape {tuple(o.shape)}; expected [B, n, {obs_dim}]")
        b, k = o.shape[0], o.shape[1]
        if leader is None:
            if k != n:
                raise ValueError(f"{k} pursuers observed; this policy has {n} actors")
            a = forward(o.transpose(0, 1))[..., 0].T
        else:
            a = forward(o.reshape(1, b * k, obs_dim)).reshape(b, k)
        return a.cpu().numpy().astype(np.float64)

    return policy


def policy_path(checkpoint_path: str | Path | None) -> Path:
    """The file a checkpoint argument names: None is the shipped policy, a run folder its
    ``policy.pt`` (or, for a run stopped before its end, its ``checkpoint.pt``)."""
    if checkpoint_path is None:
        return shipped_policy_path()
    path = Path(checkpoint_path)
    if not path.is_dir():
        return path
    for name in ("policy.pt", "checkpoint.pt"):
        if (path / name).is_file():
            return path / name
    raise CheckpointError(f"run folder {str(path)!r} holds no policy.pt (nor checkpoint.pt)")


def load_policy(checkpoint_path: str | Path | None, task: TaskConfig) -> Policy:
    """The deterministic policy of a checkpoint (``policy.pt``, a run's ``checkpoint.pt`` or a
    run folder; None: the shipped one) for ``task``. One-line ``CheckpointError`` (a
    ``ValueError``) for a missing, truncated or foreign file and for a task whose observation
    the policy does not fit."""
    pf = read_policy(policy_path(checkpoint_path))
    path, leader, n, obs_dim = pf.path, pf.leader, pf.n_actors, pf.obs_dim
    # the checkpoint's own task decides what fits: two setups can share an observation
    # length (3 pursuers with the rate entries and 4 without both observe 14 values)
    rates = pf.observe_rates
    team = int(pf.trained_task.get("n_pursuers", n if leader is None else task.n_pursuers))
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
    if leader is None and n != task.n_pursuers:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has {n} actors; the task has n_pursuers={task.n_pursuers}"
        )
    return actor_policy(pf.actor, leader)


def checkpoint_info(checkpoint_path: str | Path | None) -> dict:
    """The JSON-able metadata of a checkpoint (task, train config, episode, leader); a run
    folder as in :func:`load_policy`."""
    return read_checkpoint_info(policy_path(checkpoint_path))
