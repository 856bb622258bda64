"""The MATD3 update as a Python loop over agents, on separate per-agent layers: the numerical
reference of :class:`mamtp.training.matd3.MATD3`'s batched update (tests/training) and the baseline
of the batching benchmark (:func:`mamtp.bench.train.updates_per_second`).

It lives beside the benchmark, not in the trainer: the trainer has one update
(:class:`mamtp.training.matd3.Learners`), and the application may not import ``tests/``. It honours
every option that update honours (``critic_grad_clip`` by ``torch.nn.utils.clip_grad_norm_``
per network, an independent oracle of the stacked per-network clip).
"""

from __future__ import annotations

import torch
from torch import nn

from mamtp.training.matd3 import MATD3, td_target
from mamtp.training.networks import StackedMLP, add_skip
from mamtp.training.replay import Batch


class LoopMLP(nn.Module):
    """The same G MLPs as a :class:`StackedMLP`, as separate per-network layers evaluated by a
    Python loop (initialised as copies of its weights)."""

    def __init__(self, stacked: StackedMLP) -> None:
        super().__init__()
        self.groups = stacked.groups
        self.out_tanh = stacked.out_tanh
        self.skip = stacked.skip
        self.residual_bound = stacked.residual_bound
        self.prior = stacked.prior
        self.nets = nn.ModuleList()
        for g in range(stacked.groups):
            layers = nn.ModuleList()
            for w, b in zip(stacked.weights, stacked.biases, strict=True):
                lin = nn.Linear(w.shape[1], w.shape[2])
                with torch.no_grad():
                    lin.weight.copy_(w[g].T)
                    lin.bias.copy_(b[g, 0])
                layers.append(lin)
            self.nets.append(layers)

    def forward_one(self, g: int, x: torch.Tensor, detach: bool = False) -> torch.Tensor:
        """Network g on x [B, in] -> [B, out]."""
        h = x
        layers = self.nets[g]
        for k, lin in enumerate(layers):
            w, b = (lin.weight.detach(), lin.bias.detach()) if detach else (lin.weight, lin.bias)
            h = nn.functional.linear(h, w, b)
            if k < len(layers) - 1:
                h = torch.relu(h)
        h = add_skip(h, x, self.skip, self.residual_bound, self.prior)
        return torch.tanh(h) if self.out_tanh else h

    @torch.no_grad()
    def soft_update_from(self, online: LoopMLP, tau: float) -> None:
        for mine, theirs in zip(self.parameters(), online.parameters(), strict=True):
            mine.lerp_(theirs, tau)

    def clip_grad_norm_per_net_(self, max_norm: float) -> None:
        """Each network's gradient (all its layers) scaled to an L2 norm of at most ``max_norm``."""
        for layers in self.nets:
            nn.utils.clip_grad_norm_(layers.parameters(), max_norm)

    def to_stacked(self) -> list[torch.Tensor]:
        """Weights and biases in the stacked layout [w0, b0, w1, b1, ...] (for comparisons)."""
        out: list[torch.Tensor] = []
        for k in range(len(self.nets[0])):
            out.append(torch.stack([net[k].weight.detach().T for net in self.nets]))
            out.append(torch.stack([net[k].bias.detach()[None] for net in self.nets]))
        return out


class LoopMATD3:
    """The same update as :meth:`MATD3.update`, one Python iteration per agent and per critic,
    on separate per-agent layers (initialised as copies of a :class:`MATD3`'s networks)."""

    def __init__(self, ref: MATD3) -> None:
        self.n, self.cfg = ref.n, ref.cfg
        self.actor, self.critic = LoopMLP(ref.actor), LoopMLP(ref.critic)
        self.actor_target = LoopMLP(ref.actor_target)
        self.critic_target = LoopMLP(ref.critic_target)
        for net in (self.actor, self.critic, self.actor_target, self.critic_target):
            net.to(ref.device)
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=ref.cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=ref.cfg.critic_lr)
        self.updates = 0

    @torch.no_grad()
    def targets(self, batch: Batch, noise: torch.Tensor) -> list[torch.Tensor]:
        """Agent i's critic target y_i [B], one target critic pair at a time."""
        n, next_obs = self.n, batch.next_obs
        next_act = torch.stack(
            [self.actor_target.forward_one(j, next_obs[:, j])[:, 0] for j in range(n)], 1)
        x_next = torch.cat([next_obs.reshape(len(next_obs), -1),
                            (next_act + noise).clamp(-1.0, 1.0)], 1)
        return [td_target(batch.rew[:, i], batch.term,
                          self.critic_target.forward_one(i, x_next)[:, 0],
                          self.critic_target.forward_one(n + i, x_next)[:, 0], self.cfg.gamma)
                for i in range(n)]

    def update(self, batch: Batch, noise: torch.Tensor) -> dict[str, float]:
        """One critic step per critic, every ``policy_delay``-th call an actor step per actor
        and the soft target updates; the losses, summed over agents."""
        c, n = self.cfg, self.n
        obs, act = batch.obs, batch.act
        joint_obs = obs.reshape(obs.shape[0], -1)
        ys = self.targets(batch, noise)
        x = torch.cat([joint_obs, act], 1)
        critic_loss = sum(
            ((self.critic.forward_one(g, x)[:, 0] - ys[g % n]) ** 2).mean() for g in range(2 * n))
        self.critic_opt.zero_grad(set_to_none=True)
        critic_loss.backward()
        if c.critic_grad_clip:
            self.critic.clip_grad_norm_per_net_(c.critic_grad_clip)
        self.critic_opt.step()
        self.updates += 1
        out = {"critic_loss": critic_loss.item()}
        if self.updates % c.policy_delay == 0:
            actor_loss = torch.zeros(())
            for i in range(n):
                a = act.clone()
                a[:, i] = self.actor.forward_one(i, obs[:, i])[:, 0]
                q1 = self.critic.forward_one(i, torch.cat([joint_obs, a], 1), detach=True)
                actor_loss = actor_loss - q1.mean()
            self.actor_opt.zero_grad(set_to_none=True)
            actor_loss.backward()
            self.actor_opt.step()
            self.actor_target.soft_update_from(self.actor, c.tau)
            self.critic_target.soft_update_from(self.critic, c.tau)
            out["actor_loss"] = actor_loss.item()
        return out
