"""Stacked MLPs: G independent networks evaluated in one batched matrix product per layer.

Weights of layer l have shape [G, in, out] and biases [G, 1, out]; an input of shape
[G, B, in] (or [B, in], shared by every network) gives [G, B, out] through ``torch.baddbmm``.
Stacking all agents' actors (G = n) and critics (G = 2 n) on this agent axis replaces a Python
loop over agents (the per-agent-loop reference: :mod:`mamtp.bench.loop_matd3`).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch
from torch import nn


def skip_pairs(skip: Sequence[float] | None) -> tuple[tuple[int, float], ...] | None:
    """A flat skip (index, gain, index, gain, ...) as pairs; None or empty: no skip."""
    if skip is None or len(skip) == 0:
        return None
    if len(skip) % 2:
        raise ValueError(f"skip={list(skip)!r}: give (index, gain) pairs, flat")
    return tuple((int(skip[k]), float(skip[k + 1])) for k in range(0, len(skip), 2))


def flat_skip(pairs: tuple[tuple[int, float], ...] | None) -> list[float]:
    """The flat form of :func:`skip_pairs` (what a checkpoint stores)."""
    return [] if pairs is None else [v for pair in pairs for v in pair]


Prior = Callable[[torch.Tensor], torch.Tensor]  # inputs [..., in] -> a fixed pre-activation [..., 1]


def add_skip(h: torch.Tensor, x: torch.Tensor, pairs: tuple[tuple[int, float], ...] | None,
             residual_bound: float = 0.0, prior: Prior | None = None) -> torch.Tensor:
    """``h + sum of gain * x[..., index]`` over the skip pairs, plus ``prior(x)`` (h unchanged
    without either); with ``residual_bound`` > 0 the MLP's part is ``residual_bound * tanh(h)``."""
    if pairs is None and prior is None:
        return h
    if residual_bound > 0:
        h = residual_bound * torch.tanh(h)
    for index, gain in pairs or ():
        h = h + gain * x[..., index : index + 1]
    return h if prior is None else h + prior(x)


class StackedMLP(nn.Module):
    """G MLPs (ReLU hidden layers, linear output, optional tanh) with stacked weights."""

    def __init__(
        self,
        groups: int,
        sizes: Sequence[int],
        out_tanh: bool = False,
        generator: torch.Generator | None = None,
        skip: Sequence[float] | None = None,
        residual_bound: float = 0.0,
        prior: Prior | None = None,
    ) -> None:
        super().__init__()
        self.groups = groups
        self.prior = prior  # fixed (no weights) pre-activation added to the output: x -> [..., 1]
        # with a skip: > 0 bounds the MLP's part of the pre-activation to +-residual_bound
        # (bound * tanh(MLP)); 0 leaves it unbounded
        self.residual_bound = float(residual_bound)
        self.sizes = tuple(int(s) for s in sizes)
        self.out_tanh = out_tanh
        # fixed (not learned) skip, flat pairs (index, gain, index, gain, ...): output
        # pre-activation += sum of gain * x[..., index]
        self.skip = skip_pairs(skip)
        for index, gain in self.skip or ():
            if not (0 <= index < self.sizes[0] and math.isfinite(gain)):
                raise ValueError(f"skip ({index}, {gain}): the index must be an input entry "
                                 f"(0 to {self.sizes[0] - 1}) and the gain finite")
        if not (math.isfinite(residual_bound) and residual_bound >= 0):
            raise ValueError(f"residual_bound={residual_bound!r}: must be finite and >= 0")
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in zip(self.sizes[:-1], self.sizes[1:], strict=True):
            # torch.nn.Linear's default init: U(-1/sqrt(fan_in), 1/sqrt(fan_in))
            bound = 1.0 / math.sqrt(fan_in)
            w = (torch.rand(groups, fan_in, fan_out, generator=generator) * 2 - 1) * bound
            b = (torch.rand(groups, 1, fan_out, generator=generator) * 2 - 1) * bound
            self.weights.append(nn.Parameter(w))
            self.biases.append(nn.Parameter(b))

    def forward(
        self, x: torch.Tensor, index: slice | int | None = None, detach: bool = False
    ) -> torch.Tensor:
        """x: [G', B, in] (or [B, in] for every net) -> [G', B, out].

        ``index`` picks a subset of the G networks (a slice, a tensor of group indices, or one
        int kept as G' = 1);
        ``detach`` uses the weights without recording their gradients (inputs still get one).
        """
        ws, bs = self._layers(index, detach)
        return self._run(x, ws, bs)

    def _layers(self, index: slice | int | None, detach: bool
                ) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
        """The weights and biases of the networks ``index`` picks (views: in-place updates of
        the parameters show through), detached when ``detach``."""
        ws, bs = list(self.weights), list(self.biases)
        if index is not None:
            idx = slice(index, index + 1) if isinstance(index, int) else index
            ws = [w[idx] for w in ws]
            bs = [b[idx] for b in bs]
        if detach:
            ws = [w.detach() for w in ws]
            bs = [b.detach() for b in bs]
        return ws, bs

    def _run(self, x: torch.Tensor, ws: list[torch.Tensor], bs: list[torch.Tensor]) -> torch.Tensor:
        g = ws[0].shape[0]
        if x.dim() == 2:
            h = torch.matmul(x, ws[0]) + bs[0]  # broadcast [B, in] @ [G, in, out]
        else:
            if x.shape[0] != g:
                raise ValueError(f"input has {x.shape[0]} groups, the networks {g}")
            h = torch.baddbmm(bs[0], x, ws[0])
        for w, b in zip(ws[1:], bs[1:], strict=True):
            h = torch.baddbmm(b, torch.relu_(h), w)
        h = add_skip(h, x, self.skip, self.residual_bound, self.prior)
        return torch.tanh(h) if self.out_tanh else h

    def frozen(self, index: slice | int | None = None) -> Callable[[torch.Tensor], torch.Tensor]:
        """``forward(x, index, detach=True)`` as a function that picks and detaches the weights
        once (the same operations, bit for bit; for calls without gradients, e.g. evaluation,
        where that picking costs more than the tiny networks). The weights are views: in-place
        updates of the parameters (optimiser steps, soft updates, ``load_state_dict``) show."""
        ws, bs = self._layers(index, detach=True)
        return lambda x: self._run(x, ws, bs)

    @torch.no_grad()
    def clip_grad_norm_per_group_(self, max_norm: float) -> None:
        """Scale each network's gradient (all its layers) to an L2 norm of at most
        ``max_norm``; the G networks are clipped independently."""
        grads = [p.grad for p in self.parameters() if p.grad is not None]
        if not grads:
            return
        sq = torch.stack([g.pow(2).flatten(1).sum(1) for g in grads]).sum(0)  # [G]
        scale = (max_norm / (sq.sqrt() + 1e-6)).clamp(max=1.0)
        for g in grads:
            g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))

    @torch.no_grad()
    def soft_update_from(self, online: StackedMLP, tau: float) -> None:
        """self <- tau * online + (1 - tau) * self (all groups at once)."""
        for mine, theirs in zip(self.parameters(), online.parameters(), strict=True):
            mine.lerp_(theirs, tau)
