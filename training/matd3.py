"""MATD3 and DAO-MATD3 (the paper, Section 4.3 and Algorithm 1; docs/design.md §7), readable top to bottom.

n pursuers, each with an actor pi_i(o_i) -> a_i in [-1, 1] and two centralized critics
Q_i1, Q_i2(o_1..o_n, a_1..a_n). All n actors are one :class:`StackedMLP` (G = n); all 2n
critics another (G = 2 n, ordered [Q_11 .. Q_n1, Q_12 .. Q_n2]); one gradient step updates
every agent with one batched call per layer. TD3's three ingredients, as the MATD3 paper
(Ackermann et al. 2019) describes them:

1. clipped double Q: y_i = r_i + gamma (1 - term) min(Q'_i1, Q'_i2)(o', a~'),
2. target policy smoothing: a~'_j = clip(pi'_j(o'_j) + clip(N(0, s), -c, c), -1, 1) for every j,
3. delayed updates: actors and all target networks move every ``policy_delay`` critic steps;
   targets by Polyak averaging with rate tau.

Actor i's loss is -Q_i1 with agent i's action replaced by pi_i(o_i) and the other agents'
actions taken from the replay batch (MADDPG's centralized critic). Every agent's parameters get
only its own loss's gradient (losses are summed over agents; the networks share no weight).

DAO-MATD3 changes only who acts while collecting (:func:`pick_leader`): once the replay buffer
is full, every epsilon episodes the pursuer m with the highest mean return over the last epsilon
episodes becomes the leader, and actor m chooses the action of every pursuer from that
pursuer's own observation. Nothing is copied between agents: every actor, critic, target
network and optimizer state keeps training from its own pursuer's losses.

:class:`Learners` holds the one update, written over K learners of one config stacked on the
group axis: :class:`MATD3` is K = 1, :class:`StackedMATD3` (the side-by-side trainer) K > 1.
The per-agent-loop reference of the update lives in :mod:`mamtp.bench.loop_matd3` (the tests'
oracle and the batching benchmark's baseline).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from mamtp.training.config import TrainConfig
from mamtp.training.networks import Prior, StackedMLP, flat_skip
from mamtp.training.replay import Batch

from mamtp_mj.task import Obs, TaskConfig


def td_target(
    rew: torch.Tensor, term: torch.Tensor, q1: torch.Tensor, q2: torch.Tensor, gamma: float
) -> torch.Tensor:
    """Clipped double-Q target y = r + gamma (1 - terminated) min(q1, q2) (any equal shapes;
    ``term`` broadcast over the agent axis). A truncated transition has term = 0: it bootstraps."""
    return rew + gamma * (1.0 - term) * torch.minimum(q1, q2)


def pursuit_skip(task_obs_alpha_index: int, max_turn_per_step: float) -> tuple[int, float]:
    """A pure-pursuit actor skip: pre-activation += (pi / w_max) * (alpha_iT / pi), so that with
    a zero MLP the actor is tanh(alpha_iT / w_max), a smooth pure pursuit (the pn_prior's
    pursuit share scales its gain)."""
    return task_obs_alpha_index, float(np.pi / max_turn_per_step)


def actor_prior_skip(cfg: TrainConfig, task: TaskConfig) -> tuple[float, ...] | None:
    """The actors' fixed skip (flat index, gain pairs) of the config's ``pn_prior``, or None.

    Proportional navigation, tanh(pn_pursuit_gain * alpha_iT / w_max + pn_gain * LOS rate /
    w_max), the LOS rate being the observation's rate entry (``task.observe_rates``)."""
    if cfg.pn_prior:
        alpha_index, alpha_gain = pursuit_skip(int(Obs.BEARING), task.max_turn_per_step)
        los_index = task.los_rate_index
        return alpha_index, cfg.pn_pursuit_gain * alpha_gain, los_index, cfg.pn_gain
    return None


def pick_leader(returns: np.ndarray, epsilon: int) -> int:
    """DAO leader: the pursuer with the highest mean return over the last ``epsilon`` episodes.

    ``returns`` is [episodes, n] (per-pursuer episode returns in completion order); ties go to
    the lowest index."""
    recent = np.asarray(returns, dtype=np.float64)[-epsilon:]
    if recent.ndim != 2 or len(recent) == 0:
        raise ValueError(f"returns must be a non-empty [episodes, n] array, got {recent.shape}")
    return int(np.argmax(recent.mean(axis=0)))


def add_noise(a: np.ndarray, noise_std: float, rng: np.random.Generator | None = None
              ) -> np.ndarray:
    """Float32 actions ``clip(a + N(0, noise_std), -1, 1)`` (``a`` itself for std 0)."""
    if noise_std > 0:
        rng = rng if rng is not None else np.random.default_rng()
        a = np.clip(a + rng.normal(0.0, noise_std, a.shape), -1.0, 1.0)
    return a.astype(np.float32)


def set_lr_factor(agent: Learners, factor: float) -> None:
    """Set the learning rates of ``agent``'s Adams to its config's ``actor_lr`` and
    ``critic_lr`` times ``factor`` (the config's ``lr_schedule``, TrainConfig.lr_factor)."""
    for opt, lr in ((agent.actor_opt, agent.cfg.actor_lr), (agent.critic_opt, agent.cfg.critic_lr)):
        for group in opt.param_groups:
            group["lr"] = lr * factor


def gradient_step(opt: torch.optim.Optimizer, loss: torch.Tensor, net: StackedMLP | None = None,
                  clip: float = 0.0) -> None:
    """One optimizer step on ``loss``; with ``clip`` > 0, each of ``net``'s networks' gradient
    first scaled to an L2 norm of at most ``clip``."""
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if clip and net is not None:
        net.clip_grad_norm_per_group_(clip)
    opt.step()


class Learners:
    """K learners of one config (K n actors, 2 K n critics, targets, two Adams) and the one
    MATD3 update of all of them, learner k on its own batch and smoothing noise.

    Layout (learner-major): actor group k n + i is learner k's actor i; critic group
    q K n + k n + i is learner k's Q_{i,q+1} (every Q_1, then every Q_2: the actor step's
    critics are one slice). K = 1 is one learner's own layout (:class:`MATD3`). Adam being
    elementwise, one Adam over the stacked tensors is K Adams; the learners share one update
    count. Subclasses set the attributes below.
    """

    k: int  # learners
    n: int  # pursuers per learner
    cfg: TrainConfig
    device: torch.device
    actor: StackedMLP
    critic: StackedMLP
    actor_target: StackedMLP
    critic_target: StackedMLP
    actor_opt: torch.optim.Optimizer
    critic_opt: torch.optim.Optimizer
    updates: int  # critic gradient steps taken
    _eye: torch.Tensor  # [1, n, 1, n]: row i picks agent i's own action in actor i's joint one

    @torch.no_grad()
    def _targets(self, rew: torch.Tensor, next_obs: torch.Tensor, term: torch.Tensor,
                 noise: torch.Tensor) -> torch.Tensor:
        """Critic targets y [K n, B] (learner-major) of rewards [K, B, n], next observations
        [K, B, n, d], terminations [K, B] and smoothing noise [K, B, n]: every agent's smoothed
        target action, twin target critics."""
        k, bsz, n, d = next_obs.shape
        kn = k * n
        na = self.actor_target(next_obs.transpose(1, 2).reshape(kn, bsz, d))[..., 0]
        next_act = (na.reshape(k, n, bsz).transpose(1, 2) + noise).clamp(-1.0, 1.0)
        x_next = torch.cat([next_obs.reshape(k, bsz, -1), next_act], 2)
        q_next = self.critic_target(self._per_critic(x_next))[..., 0]  # [2Kn, B]
        return td_target(rew.transpose(1, 2).reshape(kn, bsz),
                         term[:, None].expand(k, n, bsz).reshape(kn, bsz),
                         q_next[:kn], q_next[kn:], self.cfg.gamma)

    def _update(self, obs: torch.Tensor, act: torch.Tensor, rew: torch.Tensor,
                next_obs: torch.Tensor, term: torch.Tensor, noise: torch.Tensor
                ) -> dict[str, float]:
        """One critic step of every learner on its batch (leading axis K: obs [K, B, n, d],
        act and rew [K, B, n], term [K, B]) and smoothing noise [K, B, n]; every
        ``policy_delay``-th call also an actor step and the soft target updates. Returns the
        losses, summed over learners and agents."""
        c, n = self.cfg, self.n
        k, bsz, _, d = obs.shape
        kn = k * n
        joint_obs = obs.reshape(k, bsz, -1)
        # -- critic: clipped double-Q target with smoothed target actions of every agent
        y = self._targets(rew, next_obs, term, noise)
        q = self.critic(self._per_critic(torch.cat([joint_obs, act], 2)))[..., 0]  # [2Kn, B]
        critic_loss = ((q - torch.cat([y, y])) ** 2).mean(dim=1).sum()
        gradient_step(self.critic_opt, critic_loss, self.critic, c.critic_grad_clip)
        self.updates += 1
        out = {"critic_loss": critic_loss.item()}
        # -- delayed actor step: agent i's action replaced by pi_i(o_i), the others' from the batch
        if self.updates % c.policy_delay == 0:
            pi = self.actor(obs.transpose(1, 2).reshape(kn, bsz, d))[..., 0].reshape(k, n, bsz)
            joint_act = act[:, None] * (1.0 - self._eye) + pi[..., None] * self._eye  # [K,n,B,n]
            x = torch.cat([joint_obs[:, None].expand(k, n, bsz, -1), joint_act], 3)
            q1 = self.critic(x.reshape(kn, bsz, -1), index=slice(0, kn), detach=True)[..., 0]
            actor_loss = -q1.mean(dim=1).sum()
            gradient_step(self.actor_opt, actor_loss, self.actor)
            self.actor_target.soft_update_from(self.actor, c.tau)
            self.critic_target.soft_update_from(self.critic, c.tau)
            out["actor_loss"] = actor_loss.item()
        return out

    def _per_critic(self, x: torch.Tensor) -> torch.Tensor:
        """Learner inputs [K, B, in] as the stacked critics' inputs [2 K n, B, in]."""
        k, bsz, width = x.shape
        return x[None, :, None].expand(2, k, self.n, bsz, width).reshape(2 * k * self.n, bsz, width)


class MATD3(Learners):
    """One learner: all agents' actors, twin critics, targets and Adam optimizers, batched
    over agents (:class:`Learners` with K = 1)."""

    def __init__(
        self,
        n_agents: int,
        obs_dim: int,
        cfg: TrainConfig,
        seed: int = 0,
        actor_skip: Sequence[float] | None = None,
        actor_prior: Prior | None = None,
    ) -> None:
        self.k, self.n, self.obs_dim, self.cfg = 1, n_agents, obs_dim, cfg
        self.device = torch.device(cfg.device)
        self.gen = torch.Generator().manual_seed(seed)  # init and smoothing noise (CPU stream)
        joint = n_agents * obs_dim + n_agents
        hidden = list(cfg.hidden)
        self.actor_skip = actor_skip  # fixed skip of the actors (the config's prior), flat pairs
        self.actor_prior = actor_prior  # fixed scripted prior of the actors (mamtp.training.priors)
        bound = cfg.residual_bound
        self.actor = StackedMLP(n_agents, [obs_dim, *hidden, 1], out_tanh=True,
                                generator=self.gen, skip=actor_skip, residual_bound=bound,
                                prior=actor_prior)
        if actor_skip or actor_prior:  # with a prior, an untrained actor is the prior (a residual)
            with torch.no_grad():
                self.actor.weights[-1].zero_()
                self.actor.biases[-1].zero_()
        self.critic = StackedMLP(2 * n_agents, [joint, *hidden, 1], generator=self.gen)
        self.actor_target = StackedMLP(n_agents, [obs_dim, *hidden, 1], out_tanh=True,
                                       skip=actor_skip, residual_bound=bound, prior=actor_prior)
        self.critic_target = StackedMLP(2 * n_agents, [joint, *hidden, 1])
        self.actor_target.load_state_dict(self.actor.state_dict())
        self.critic_target.load_state_dict(self.critic.state_dict())
        for net in (self.actor, self.critic, self.actor_target, self.critic_target):
            net.to(self.device)
        for p in (*self.actor_target.parameters(), *self.critic_target.parameters()):
            p.requires_grad_(False)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=cfg.actor_lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=cfg.critic_lr)
        self.updates = 0
        self._eye = torch.eye(n_agents, device=self.device)[None, :, None, :]

    # ---- acting ----
    @torch.no_grad()
    def act(
        self,
        obs: np.ndarray,
        noise_std: float = 0.0,
        rng: np.random.Generator | None = None,
        leader: int | None = None,
    ) -> np.ndarray:
        """Actions [B, n] in [-1, 1] for observations [B, n, obs_dim]; with ``leader`` set,
        actor ``leader`` acts for every pursuer (DAO); Gaussian noise of std ``noise_std``."""
        o = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
        b = o.shape[0]
        if leader is None:
            a = self.actor(o.transpose(0, 1))[..., 0].T  # [B, n]
        else:
            a = self.actor(o.reshape(1, b * self.n, self.obs_dim), index=leader).reshape(b, self.n)
        return add_noise(a.cpu().numpy(), noise_std, rng)

    def smoothing_noise(self, batch_size: int) -> torch.Tensor:
        """Clipped target-smoothing noise [B, n] (drawn from this agent's own generator)."""
        c = self.cfg
        eps = torch.randn(batch_size, self.n, generator=self.gen) * c.target_noise
        return eps.clamp(-c.target_noise_clip, c.target_noise_clip).to(self.device)

    # ---- learning ----
    def target(self, batch: Batch, noise: torch.Tensor) -> torch.Tensor:
        """Critic targets y [n, B] of a batch and smoothing noise [B, n]."""
        return self._targets(batch.rew[None], batch.next_obs[None], batch.term[None], noise[None])

    def update(self, batch: Batch, noise: torch.Tensor | None = None) -> dict[str, float]:
        """One critic gradient step for every agent; every ``policy_delay``-th call also an
        actor step and the soft target updates. ``noise`` [B, n]: the smoothing noise (drawn
        when None). Returns the losses (summed over agents)."""
        if noise is None:
            noise = self.smoothing_noise(batch.obs.shape[0])
        return self._update(*(t[None] for t in batch), noise[None])

    # ---- state ----
    def state_dict(self) -> dict:
        """Every tensor of the learner (plain dicts and tensors: weights_only-loadable)."""
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "updates": self.updates,
            "gen": self.gen.get_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        for name in ("actor", "critic", "actor_target", "critic_target"):
            getattr(self, name).load_state_dict(state[name])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.updates = int(state["updates"])
        self.gen.set_state(state["gen"])


class StackedMATD3(Learners):
    """K :class:`MATD3` learners of one config stacked on the group axis (:class:`Learners`'
    layout), for one batched update of all of them (the side-by-side trainer,
    :mod:`mamtp.training.side_by_side`). The learners must be in lockstep (the same update count:
    one Adam step count). Each learner draws its smoothing noise from its own generator.
    While stacked, the K :class:`MATD3` objects are stale: :meth:`sync` writes learner k's
    slices back into it.
    """

    def __init__(self, agents: Sequence[MATD3]) -> None:
        a0 = agents[0]
        if any(a.updates != a0.updates or a.n != a0.n or a.obs_dim != a0.obs_dim
               for a in agents):
            raise ValueError("stacked learners must share n, obs_dim and their update count")
        self.agents, self.k, self.n, self.cfg = list(agents), len(agents), a0.n, a0.cfg
        self.device, self.updates = a0.device, a0.updates
        kn = self.k * self.n
        # stacked critic group j holds learner-major group perm[j] of cat(critics)
        self._perm = torch.tensor([k * 2 * self.n + q * self.n + i for q in range(2)
                                   for k in range(self.k) for i in range(self.n)])
        self._eye = torch.eye(self.n, device=self.device)[None, :, None, :]  # [1, n, 1, n]
        self.nets: dict[str, StackedMLP] = {}
        for name in ("actor", "critic", "actor_target", "critic_target"):
            net = getattr(a0, name)
            groups = kn if name.startswith("actor") else 2 * kn
            stacked = StackedMLP(groups, net.sizes, out_tanh=net.out_tanh,
                                 generator=torch.Generator(), skip=flat_skip(net.skip),
                                 residual_bound=net.residual_bound, prior=net.prior).to(self.device)
            with torch.no_grad():
                for mine, *theirs in zip(stacked.parameters(),
                                         *(getattr(a, name).parameters() for a in agents),
                                         strict=True):
                    mine.copy_(self._stack(name, theirs))
            if name.endswith("target"):
                for p in stacked.parameters():
                    p.requires_grad_(False)
            self.nets[name] = stacked
        self.actor, self.critic = self.nets["actor"], self.nets["critic"]
        self.actor_target, self.critic_target = self.nets["actor_target"], self.nets["critic_target"]
        self.actor_opt = self._stack_adam("actor", [a.actor_opt for a in agents], a0.cfg.actor_lr)
        self.critic_opt = self._stack_adam("critic", [a.critic_opt for a in agents],
                                           a0.cfg.critic_lr)

    def _stack(self, name: str, tensors: Sequence[torch.Tensor]) -> torch.Tensor:
        cat = torch.cat(list(tensors))
        return cat if name.startswith("actor") else cat[self._perm.to(cat.device)]

    def _rows(self, name: str, k: int) -> torch.Tensor:
        """The stacked groups of learner k, in its own group order."""
        n = self.n
        if name.startswith("actor"):
            return torch.arange(k * n, (k + 1) * n)
        kn = self.k * n
        return torch.tensor([q * kn + k * n + i for q in range(2) for i in range(n)])

    def _stack_adam(self, name: str, opts: Sequence[torch.optim.Optimizer], lr: float
                    ) -> torch.optim.Optimizer:
        net = self.nets[name]
        opt = torch.optim.Adam(net.parameters(), lr=lr)
        per_agent = [list(o.param_groups[0]["params"]) for o in opts]
        for j, p in enumerate(net.parameters()):
            states = [o.state.get(params[j]) for o, params in zip(opts, per_agent, strict=True)]
            if any(s for s in states):
                opt.state[p] = {"step": states[0]["step"].clone(),
                                **{key: self._stack(name, [s[key] for s in states])
                                   for key in ("exp_avg", "exp_avg_sq")}}
        return opt

    @torch.no_grad()
    def sync(self, k: int) -> MATD3:
        """Write learner k's slices (networks, Adam moments, update count) back into its
        :class:`MATD3`; returns it."""
        agent = self.agents[k]
        for name, net in self.nets.items():
            rows = self._rows(name, k).to(self.device)
            for mine, theirs in zip(getattr(agent, name).parameters(), net.parameters(),
                                    strict=True):
                mine.copy_(theirs[rows])
        for name, opt, own in (("actor", self.actor_opt, agent.actor_opt),
                               ("critic", self.critic_opt, agent.critic_opt)):
            rows = self._rows(name, k).to(self.device)
            for p, q in zip(opt.param_groups[0]["params"], own.param_groups[0]["params"],
                            strict=True):
                if p in opt.state:
                    s = opt.state[p]
                    own.state[q] = {"step": s["step"].clone(), "exp_avg": s["exp_avg"][rows],
                                    "exp_avg_sq": s["exp_avg_sq"][rows]}
        agent.updates = self.updates
        return agent

    # ---- acting ----
    @torch.no_grad()
    def act_mean(self, obs: torch.Tensor, learners: Sequence[int],
                 leaders: Sequence[int | None]) -> list[torch.Tensor]:
        """Deterministic actions [B, n] of the learners ``learners`` (indices in this stack)
        for their observations ``obs`` [len(learners), B, n, d], actor ``leaders[j]`` acting
        for every pursuer where set (DAO): as :meth:`MATD3.act` (noise-free), bit for bit."""
        out: list[torch.Tensor | None] = [None] * len(learners)
        n, d = self.n, obs.shape[-1]
        own = [j for j, lead in enumerate(leaders) if lead is None]
        led = [j for j, lead in enumerate(leaders) if lead is not None]
        if own:
            rows = torch.cat([self._rows("actor", learners[j]) for j in own]).to(self.device)
            x = obs[own].transpose(1, 2).reshape(len(own) * n, -1, d)
            a = self._forward_rows(self.actor, x, rows)[..., 0].reshape(len(own), n, -1)
            for slot, j in enumerate(own):
                out[j] = a[slot].T
        for j in led:  # one call each: a one-group product rounds as MATD3.act's does
            x = obs[j].reshape(1, -1, d)
            out[j] = self.actor(x, index=learners[j] * n + leaders[j]).reshape(-1, n)
        return out  # type: ignore[return-value]

    @staticmethod
    def _forward_rows(net: StackedMLP, x: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
        """``net`` restricted to the groups ``rows`` (all of them: the whole net) on x."""
        if len(rows) == net.groups and bool((rows == torch.arange(len(rows), device=rows.device)).all()):
            return net(x)
        return net(x, index=rows)

    # ---- learning ----
    def update(self, batches: Sequence[Batch], noises: Sequence[torch.Tensor] | None = None
               ) -> dict[str, float]:
        """One :meth:`MATD3.update` of every stacked learner, learner k on ``batches[k]``
        (smoothing noise ``noises[k]``, drawn from learner k's generator when None)."""
        stacked = [torch.stack(list(t)) for t in zip(*batches, strict=True)]
        if noises is None:
            noises = [a.smoothing_noise(stacked[0].shape[1]) for a in self.agents]
        return self._update(*stacked, torch.stack(list(noises)))
