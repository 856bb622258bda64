"""Scripted priors an actor learns a residual on (beyond the paper; docs/fast_evaders.md).

The config's ``encircle_prior`` makes every actor ``tanh(bound * tanh(MLP(o)) + atanh(a_enc(o)))``,
``a_enc`` being the scripted encircle pursuer's action (mamtp_mj.evaluation.scripted) clipped to
+-:data:`PRIOR_CLIP`: with the MLP's output layer at zero an untrained actor flies encircle, and
learning moves it at most ``residual_bound`` away in pre-activation. The prior is a fixed
function of the observation (no weights, no gradient), rebuilt from a policy file's task.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from mamtp_mj.evaluation.scripted import encircle_policy
from mamtp_mj.task import TaskConfig, task_from_dict

PRIOR_CLIP = 0.995  # |a_enc| is clipped to this before atanh (atanh(0.995) = 3.0)


class EncirclePrior:
    """Observations ``[..., obs_dim]`` (with rate entries) -> pre-activations ``[..., 1]``."""

    name = "encircle"

    def __init__(self, task: TaskConfig) -> None:
        self.task = task
        self._policy = encircle_policy(task)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        action = self._policy(x.detach().cpu().numpy())
        pre = np.arctanh(np.clip(action, -PRIOR_CLIP, PRIOR_CLIP))
        return torch.as_tensor(pre, dtype=x.dtype, device=x.device)[..., None]


PRIORS = {EncirclePrior.name: EncirclePrior}


def actor_prior(encircle: bool, task: TaskConfig) -> EncirclePrior | None:
    """The actors' scripted prior of a config (``encircle_prior``) on ``task``, or None."""
    return EncirclePrior(task) if encircle else None


def prior_from_file(name: str, task: Mapping[str, Any]) -> EncirclePrior | None:
    """The prior a policy file names (``actor_prior``; "" or absent: none), on its task."""
    if not name:
        return None
    if name not in PRIORS:
        raise ValueError(f"actor_prior {name!r} is unknown; known: {sorted(PRIORS)}")
    return PRIORS[name](task_from_dict(dict(task)))
