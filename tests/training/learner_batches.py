"""Random replay batches for the learner tests, and k separate learners stepped beside their
stacked copy (``from learner_batches import ...``, as ``tests/app/loopback.py`` is imported)."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from mamtp.training.matd3 import MATD3, StackedMATD3
from mamtp.training.replay import Batch


def random_batch(gen: torch.Generator, b: int, n: int, d: int, reward_std: float = 10.0
                 ) -> Batch:
    """b random joint transitions of n agents with d-dimensional observations: actions in
    [-1, 1], rewards of std ``reward_std``, 30 % of them terminated."""
    return Batch(torch.randn(b, n, d, generator=gen), torch.rand(b, n, generator=gen) * 2 - 1,
                 torch.randn(b, n, generator=gen) * reward_std,
                 torch.randn(b, n, d, generator=gen), (torch.rand(b, generator=gen) < 0.3).float())


def step_alone_and_stacked(alone: Sequence[MATD3], stack: StackedMATD3, gen: torch.Generator,
                           steps: int, b: int, reward_std: float = 10.0) -> None:
    """``steps`` updates of every separate learner and of the stacked learner, learner k on
    the same fresh batch of b transitions in both."""
    n, d = alone[0].n, alone[0].obs_dim
    for _ in range(steps):
        batches = [random_batch(gen, b, n, d, reward_std) for _ in alone]
        for agent, batch in zip(alone, batches, strict=True):
            agent.update(batch)
        stack.update(batches)
