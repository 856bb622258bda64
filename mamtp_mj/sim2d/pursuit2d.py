"""The fast batched 2D pursuit model (docs/design.md §3 to §6): ``B`` environments as ``[B, ...]`` arrays.

One ``step`` moves every pursuer (heading integration + APF), every alive evader (its path), tests
captures and collisions swept along the step, removes captured evaders, pays the reward of
Eq. 5 to 7, reassigns targets, and resets every environment that ended, each on its own.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from mamtp_mj.rules.allocation import allocate
from mamtp_mj.rules.evaders import evader_step
from mamtp_mj.rules.events import (
    Outcome,
    capture_matrix,
    collision_pairs,
    gather_targets,
    initial_state,
    nearest_other_distance,
    observe,
    reward,
)
from mamtp_mj.rules.motion import check_actions, norm2, pursuer_step
from mamtp_mj.task import TaskConfig


def env_generators(seed: int | Sequence[int] | Sequence[np.random.Generator] | None, num_envs: int
                   ) -> list[np.random.Generator]:
    """One independent generator per environment.

    An int seed ``s`` gives environment ``b`` the stream ``SeedSequence(s, spawn_key=(b,))``; a
    sequence of ``B`` seeds gives environment ``b`` the stream of a single environment seeded
    ``seeds[b]``, so that ``B`` batched environments equal ``B`` single runs; a sequence of
    ``B`` generators is used as it is (e.g. the concatenated ``env_generators`` of several
    seeds: one batch of K B environments equal to K batches of B).
    """
    if seed is None or isinstance(seed, (int, np.integer)):
        root = np.random.SeedSequence(None if seed is None else int(seed))
        return [np.random.default_rng(np.random.SeedSequence(root.entropy, spawn_key=(b,)))
                for b in range(num_envs)]
    seeds = list(seed)
    if len(seeds) != num_envs:
        raise ValueError(f"got {len(seeds)} seeds for num_envs={num_envs}; give one per environment")
    if all(isinstance(s, np.random.Generator) for s in seeds):
        return seeds
    return [np.random.default_rng(np.random.SeedSequence(int(s), spawn_key=(0,))) for s in seeds]


class Pursuit2D:
    """``B`` independent 2D pursuit environments stepped together.

    ``reset()`` returns observations ``[B, n, obs_dim]`` float32. ``step(actions)`` takes
    actions ``[B, n]`` in [-1, 1] (finite values outside are clipped; NaN, infinity or a wrong
    shape raise ``ValueError``) and returns ``(obs, reward [B, n], terminated [B], truncated [B],
    info)``. Environments that ended are reset at once: ``obs`` holds their new first
    observation and ``info["final_obs"]`` the last one of the ended episode. ``info`` keys:
    ``outcome`` (``Outcome`` of the episode that ended this step, RUNNING elsewhere),
    ``episode_steps``, ``captures``, ``episode_return`` [B, n], ``reassignments``,
    ``assignment`` [B, n] (current), ``final_obs``.
    With ``auto_reset=False`` ended environments stay ended (and are not stepped) until
    ``reset()``; ``active`` tells which still run.
    """

    def __init__(
        self,
        task: TaskConfig,
        num_envs: int = 1,
        seed: int | Sequence[int] | Sequence[np.random.Generator] | None = None,
        auto_reset: bool = True,
        collision_distance: float | None = None,
    ) -> None:
        if int(num_envs) < 1:
            raise ValueError(f"num_envs={num_envs} is not allowed: must be at least 1")
        if collision_distance is not None and not collision_distance >= task.body_diameter:
            raise ValueError(f"collision_distance={collision_distance!r} is not allowed: must be "
                             f"at least body_diameter={task.body_diameter}")
        self.task = task
        # pursuer-pursuer collisions are judged at this centre distance (m): the task's R_i, or
        # more in training (TrainConfig.collision_margin), never less
        self.collision_distance = task.body_diameter if collision_distance is None else float(
            collision_distance)
        self.num_envs = int(num_envs)
        self.auto_reset = auto_reset
        self.n, self.m = task.n_pursuers, task.n_evaders
        self.obs_dim = task.obs_dim
        self._rngs = env_generators(seed, self.num_envs)
        b, n, m = self.num_envs, self.n, self.m
        self.p_pos = np.zeros((b, n, 2))
        self.p_head = np.zeros((b, n))
        self.p_turn = np.zeros((b, n))
        self.e_pos = np.zeros((b, m, 2))
        self.e_alive = np.ones((b, m), dtype=bool)
        self.eta = np.ones((b, m))
        self.assignment = np.zeros((b, n), dtype=np.int64)
        self.steps = np.zeros(b, dtype=np.int64)
        self.captures = np.zeros(b, dtype=np.int64)
        self.reassignments = np.zeros(b, dtype=np.int64)
        self.ep_return = np.zeros((b, n))
        self.active = np.ones(b, dtype=bool)
        # perceived positions one policy step earlier, for the observation's rates
        # (task.observe_rates); ``_fresh``: no earlier step in this episode yet (the next step
        # is its first)
        self._prev_p = np.zeros((b, n, 2))
        self._prev_e = np.zeros((b, m, 2))
        self._fresh = np.ones(b, dtype=bool)
        self._rows = np.arange(b)[:, None]
        self._ready = False

    # ---- resets ----
    def reset(self, seed: int | Sequence[int] | None = None) -> np.ndarray:
        """Reset every environment (reseeding first when ``seed`` is given); returns observations."""
        if seed is not None:
            self._rngs = env_generators(seed, self.num_envs)
        self._reset_envs(np.arange(self.num_envs))
        self._ready = True
        return self.observe()

    def _reset_envs(self, idx: np.ndarray, allocate: bool = True) -> None:
        for b in idx:
            state = initial_state(self.task, self._rngs[b])
            self.p_pos[b] = state["p_pos"]
            self.p_head[b] = state["p_head"]
            self.e_pos[b] = state["e_pos"]
            self.eta[b] = state["eta"]
        self.p_turn[idx] = 0.0
        self.e_alive[idx] = True
        self.steps[idx] = 0
        self.captures[idx] = 0
        self.reassignments[idx] = 0
        self.ep_return[idx] = 0.0
        self.active[idx] = True
        self._fresh[idx] = True
        if allocate:
            self.assignment[idx] = self._allocate(idx)

    def _perceived_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """Pursuer ``[B, n, 2]`` and evader ``[B, m, 2]`` positions as the pursuers perceive them
        (observation and allocation): the true ones in 2D, the estimated ones in 3D."""
        return self.p_pos, self.e_pos

    def _perceived_xy_before(self) -> tuple[np.ndarray, np.ndarray]:
        """Pursuer and evader positions one policy step ago as perceived, for the observation's
        rates (``observe_rates``): the recorded ones in 2D; the 3D model extrapolates back."""
        return self._prev_p, self._prev_e

    def _allocate(self, idx: np.ndarray) -> np.ndarray:
        strategy = self.task.allocation
        p_xy, e_xy = self._perceived_xy()
        args = (p_xy[idx], e_xy[idx], self.e_alive[idx])
        if strategy.sampled:  # per-env streams keep runs reproducible
            return np.concatenate([
                allocate(strategy, *(a[k:k + 1] for a in args),
                         samples=self.task.policy3_samples, rng=self._rngs[b])
                for k, b in enumerate(idx)
            ]) if len(idx) else np.zeros((0, self.n), dtype=np.int64)
        return allocate(strategy, *args)

    def observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Current observations ``[B, n, obs_dim]`` float32 (of the environments ``idx`` only,
        when given)."""
        p_xy, e_xy = self._perceived_xy()
        p_before, e_before = self._perceived_xy_before()
        parts = (p_xy, self.p_head, self.p_turn, e_xy, self.assignment, p_before, e_before,
                 self._fresh)
        if idx is not None:
            parts = tuple(a[idx] for a in parts)
        return observe(self.task, *parts)

    # ---- one policy step ----
    def _advance(
        self, act: np.ndarray, target0: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Move every agent through one policy step: the only part a 3D model replaces.

        Returns (new headings [B, n], pursuer positions [B, n, 2], evader positions [B, m, 2],
        extra collisions [B] (none in 2D), crashes [B] (none in 2D)).
        ``target0`` [B, n, 2]: each pursuer's current target position.
        """
        has_target = self.e_alive[self._rows, np.maximum(self.assignment, 0)]
        head1, _, p1 = pursuer_step(self.p_pos, self.p_head, act, target0, self.task, has_target)
        e1 = evader_step(self.e_pos, self.e_alive, self.p_pos, self.eta, self.task)
        none = np.zeros(self.num_envs, dtype=bool)
        return head1, p1, e1, none, none

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        task = self.task
        act = check_actions(actions, (self.num_envs, self.n))
        run = self.active
        p0, e0, alive0 = self.p_pos, self.e_pos, self.e_alive
        if task.observe_rates:  # copies: in 3D these are views of the estimator's state
            seen_p0, seen_e0 = (np.array(a, dtype=np.float64) for a in self._perceived_xy())
        target0 = gather_targets(e0, self.assignment)
        if run.any():
            head1, p1, e1, contact, crashed = self._advance(act, target0)
        else:  # every environment has ended (auto_reset off): nothing moves
            head1, p1, e1 = self.p_head, p0, e0
            contact = crashed = np.zeros(self.num_envs, dtype=bool)
        # frozen (ended, not auto-reset) environments keep their state
        p1 = np.where(run[:, None, None], p1, p0)
        head1 = np.where(run[:, None], head1, self.p_head)
        e1 = np.where(run[:, None, None], e1, e0)

        caught = capture_matrix(p0, p1, e0, e1, alive0, task) & run[:, None, None]  # [B, n, m]
        captured = caught.any(axis=1)  # [B, m]
        collided = (collision_pairs(p0, p1, task, self.collision_distance).any(axis=1) | contact) & run
        crashed = crashed & run & ~collided
        captor = caught.any(axis=2)
        own_taken = captured[self._rows, np.maximum(self.assignment, 0)]

        scale = task.arena_radius
        target1 = gather_targets(e1, self.assignment)
        d_before = norm2(target0 - p0) / scale
        d_after = norm2(target1 - p1) / scale
        nearest = nearest_other_distance(p1) / scale
        rew = reward(task, d_before, d_after, nearest, captor, own_taken & ~captor)
        rew = np.where(run[:, None], rew, 0.0)

        self.p_pos, self.p_head, self.e_pos = p1, head1, e1
        self.p_turn = np.where(run[:, None], act, self.p_turn)
        self.e_alive = alive0 & ~captured
        self.steps = self.steps + run
        self.captures = self.captures + captured.sum(axis=1)
        self.ep_return = self.ep_return + rew
        if task.observe_rates:  # frozen (ended) environments keep their last observation
            self._prev_p = np.where(run[:, None, None], seen_p0, self._prev_p)
            self._prev_e = np.where(run[:, None, None], seen_e0, self._prev_e)
        self._fresh = self._fresh & ~run

        success = ~self.e_alive.any(axis=1) & run & ~collided & ~crashed
        terminated = success | collided | crashed
        truncated = (self.steps >= task.max_steps) & run & ~terminated
        done = terminated | truncated

        reassign = run & ~done & (captured.any(axis=1) | (self.steps % task.reassign_every == 0))
        outcome = np.full(self.num_envs, Outcome.RUNNING, dtype=np.int64)
        outcome[success] = Outcome.SUCCESS
        outcome[collided] = Outcome.COLLISION
        outcome[truncated] = Outcome.TIMEOUT
        outcome[crashed] = Outcome.CRASH
        info: dict[str, Any] = {
            "outcome": outcome,
            "episode_steps": self.steps.copy(),
            "captures": self.captures.copy(),
            "episode_return": self.ep_return.copy(),
        }
        count_before = self.reassignments.copy()  # final for the ended episodes
        ended = np.flatnonzero(done)
        restart = ended if self.auto_reset else ended[:0]
        if restart.size:  # the last observation of each ended episode, before its reset
            last = self.observe(restart)
            self._reset_envs(restart, allocate=False)
        elif ended.size:
            self.active = self.active & ~done
        # one allocation for the reassigned environments and the restarted ones
        idx = np.flatnonzero(reassign)
        todo = np.concatenate([idx, restart])
        if todo.size:
            self.assignment[todo] = self._allocate(todo)
            self.reassignments[idx] += 1
        info["reassignments"] = np.where(done, count_before, self.reassignments)
        obs = self.observe()
        final_obs = obs
        if restart.size:
            final_obs = obs.copy()
            final_obs[restart] = last
        info["final_obs"] = final_obs
        info["assignment"] = self.assignment.copy()
        return obs, rew.astype(np.float32), terminated, truncated, info
