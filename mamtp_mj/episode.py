"""The task's episode apart from its dynamics (docs/design.md §3 to §6).

:class:`PursuitEpisode` holds everything the task decides: the starts, the swept captures and
collisions, the reward of Eq. 5 to 7, the outcomes, the reassignments and the auto-reset, for
``B`` environments as ``[B, ...]`` arrays. How the agents move between two policy steps, and
what the pursuers perceive of the positions, is a :class:`Dynamics`: the paper's 2D kinematics
(``mamtp_mj.sim2d.pursuit2d``) and the MuJoCo quadrotors (``mamtp_mj.sim3d.quadrotors``) each
implement it, and the episode drives it.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from mamtp_mj.rules.allocation import allocate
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
from mamtp_mj.rules.motion import check_actions, norm2
from mamtp_mj.task import TaskConfig

Seed = int | Sequence[int] | Sequence[np.random.Generator] | None
XY = tuple[np.ndarray, np.ndarray]  # pursuer [B, n, 2] and evader [B, m, 2] positions, m


def env_generators(seed: Seed, num_envs: int) -> list[np.random.Generator]:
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


@dataclass(frozen=True)
class Frame:
    """The episode's state as a dynamics reads it: the episode's own arrays, not copies."""

    p_pos: np.ndarray  # [B, n, 2] m, pursuers (true)
    p_head: np.ndarray  # [B, n] rad
    e_pos: np.ndarray  # [B, m, 2] m, evaders (true; a captured one stays where it was caught)
    e_alive: np.ndarray  # [B, m] bool
    eta: np.ndarray  # [B, m] the evaders' path parameters (initial_state)
    assignment: np.ndarray  # [B, n] target index of each pursuer
    fresh: np.ndarray  # [B] bool: no step yet in this episode
    active: np.ndarray  # [B] bool: still running (the environments a step moves)

    def has_target(self) -> np.ndarray:
        """[B, n] bool: the pursuer's assigned evader is alive."""
        rows = np.arange(self.assignment.shape[0])[:, None]
        return self.e_alive[rows, np.maximum(self.assignment, 0)]


class Motion(NamedTuple):
    """One policy step of a dynamics: where the agents are, and what the motion itself ended."""

    p_head: np.ndarray  # [B, n] rad, new headings
    p_pos: np.ndarray  # [B, n, 2] m
    e_pos: np.ndarray  # [B, m, 2] m
    contact: np.ndarray  # [B] bool: a collision the dynamics saw (MuJoCo contacts), beyond the swept test
    crashed: np.ndarray  # [B] bool: the dynamics failed (a flip, a fall, a non-finite state)


@runtime_checkable
class Dynamics(Protocol):
    """How ``num_envs`` environments move between two policy steps, and what is perceived.

    The episode calls ``reset`` after it has drawn the starts of the environments ``idx``
    (``frame`` holds them; ``rngs`` are the environments' generators, all B, whose streams
    are the episode's: a dynamics may spawn child streams, never draw from them), ``advance``
    once per step with the clipped actions ``[B, n]`` and each pursuer's target position
    ``[B, n, 2]`` (the environments not ``frame.active`` are frozen by the episode whatever
    it returns), ``perceived`` / ``perceived_before`` for the observation and the
    allocation, and ``step_info`` at the end of every step for its extra ``info`` entries.
    """

    num_envs: int

    def reset(self, idx: np.ndarray, frame: Frame, rngs: Sequence[np.random.Generator]) -> None: ...

    def advance(self, frame: Frame, act: np.ndarray, target0: np.ndarray) -> Motion: ...

    def perceived(self, frame: Frame) -> XY: ...

    def perceived_before(self, frame: Frame, recorded: XY) -> XY: ...

    def step_info(self, frame: Frame) -> dict[str, Any]: ...


class PursuitEpisode:
    """``B`` independent pursuit episodes stepped together, the agents moved by ``dynamics``.

    ``reset()`` returns observations ``[B, n, obs_dim]`` float32. ``step(actions)`` takes
    actions ``[B, n]`` in [-1, 1] (finite values outside are clipped; NaN, infinity or a wrong
    shape raise ``ValueError``) and returns ``(obs, reward [B, n], terminated [B], truncated [B],
    info)``. Environments that ended are reset at once: ``obs`` holds their new first
    observation and ``info["final_obs"]`` the last one of the ended episode. ``info`` keys:
    ``outcome`` (``Outcome`` of the episode that ended this step, RUNNING elsewhere),
    ``episode_steps``, ``captures``, ``episode_return`` [B, n], ``reassignments``,
    ``assignment`` [B, n] (current), ``final_obs``, then the dynamics' ``step_info``.
    With ``auto_reset=False`` ended environments stay ended (and are not stepped) until
    ``reset()``; ``active`` tells which still run.

    ``collision_distance`` (m): pursuer-pursuer collisions are judged at this centre distance,
    the task's R_i by default; a training environment may widen it (``TrainConfig.
    collision_margin``, ``mamtp.training.environment``), never narrow it.
    """

    def __init__(self, task: TaskConfig, dynamics: Dynamics, seed: Seed = None,
                 auto_reset: bool = True, collision_distance: float | None = None) -> None:
        if collision_distance is not None and not collision_distance >= task.body_diameter:
            raise ValueError(f"collision_distance={collision_distance!r} is not allowed: must be "
                             f"at least body_diameter={task.body_diameter}")
        self.task = task
        self.dynamics = dynamics
        self.collision_distance = task.body_diameter if collision_distance is None else float(
            collision_distance)
        self.num_envs = b = int(dynamics.num_envs)
        self.auto_reset = auto_reset
        self.n, self.m = n, m = task.n_pursuers, task.n_evaders
        self.obs_dim = task.obs_dim
        self._rngs = env_generators(seed, b)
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
        # (task.observe_rates); ``_fresh``: no earlier step in this episode yet
        self._prev_p = np.zeros((b, n, 2))
        self._prev_e = np.zeros((b, m, 2))
        self._fresh = np.ones(b, dtype=bool)
        self._rows = np.arange(b)[:, None]
        self._ready = False

    def frame(self) -> Frame:
        """The present state, as the dynamics read it."""
        return Frame(self.p_pos, self.p_head, self.e_pos, self.e_alive, self.eta, self.assignment,
                     self._fresh, self.active)

    # ---- state (exact resume) ----
    _ARRAYS = ("p_pos", "p_head", "p_turn", "e_pos", "e_alive", "eta", "assignment", "steps",
               "captures", "reassignments", "ep_return", "active", "_prev_p", "_prev_e", "_fresh")

    def state_dict(self, rows: slice | None = None) -> dict[str, Any]:
        """The full state of the environments ``rows`` (all when None): the episode's arrays
        (copies), each environment's generator state (a JSON string: weights_only-safe) and the
        dynamics' ``state_dict(rows)``. :meth:`load_state_dict` into an episode of the same task
        and dynamics continues them bit for bit."""
        rows = slice(None) if rows is None else rows
        dyn = getattr(self.dynamics, "state_dict", None)
        if dyn is None:
            raise TypeError(f"{type(self.dynamics).__name__} keeps no state_dict: its "
                            "environments cannot be saved")
        return {"arrays": {name: np.array(getattr(self, name)[rows]) for name in self._ARRAYS},
                "rngs": [json.dumps(g.bit_generator.state) for g in self._rngs[rows]],
                "dynamics": dyn(rows), "ready": self._ready}

    def load_state_dict(self, state: dict[str, Any], rows: slice | None = None) -> None:
        """Put a :meth:`state_dict` into the environments ``rows`` (all when None); a shape
        that does not fit raises a one-line ``ValueError``."""
        rows = slice(None) if rows is None else rows
        for name in self._ARRAYS:
            mine, saved = getattr(self, name), np.asarray(state["arrays"][name])
            if saved.shape != mine[rows].shape:
                raise ValueError(f"saved episode array {name} has shape {saved.shape}, "
                                 f"{mine[rows].shape} expected")
            mine = mine.copy()  # a step may have left a view behind
            mine[rows] = saved
            setattr(self, name, mine)
        rngs = list(range(self.num_envs))[rows]
        for b, text in zip(rngs, state["rngs"], strict=True):
            self._rngs[b].bit_generator.state = json.loads(text)
        self.dynamics.load_state_dict(state["dynamics"], rows)  # type: ignore[attr-defined]
        self._ready = bool(state["ready"])

    # ---- resets ----
    def reset(self, seed: Seed = None) -> np.ndarray:
        """Reset every environment (reseeding first when ``seed`` is given); returns observations."""
        if seed is not None:
            self._rngs = env_generators(seed, self.num_envs)
        self._reset_envs(np.arange(self.num_envs))
        self._ready = True
        return self.observe()

    def reset_envs(self, idx: Sequence[int] | np.ndarray, seeds: Sequence[int]) -> np.ndarray:
        """Restart the environments ``idx``, environment ``idx[k]`` as a single environment
        seeded ``[seeds[k]]`` (``reset(seed=[seeds[k]])``); returns every observation
        ``[B, n, obs_dim]``. The others go on untouched."""
        idx = np.asarray(idx, dtype=np.int64).reshape(-1)
        if len(seeds) != len(idx):
            raise ValueError(f"got {len(seeds)} seeds for {len(idx)} environments")
        for b, rng in zip(idx, env_generators(list(seeds), len(idx)), strict=True):
            self._rngs[int(b)] = rng
        self._reset_envs(idx)
        self._ready = True
        return self.observe()

    def _reset_envs(self, idx: np.ndarray, allocate: bool = True) -> None:
        """New starts for the environments ``idx``; with ``allocate`` their first allocation,
        on the true start positions (a step's restarts are allocated with the step's others)."""
        idx = np.asarray(idx, dtype=np.int64)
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
            self.assignment[idx] = self._allocate(idx, (self.p_pos, self.e_pos))
        self.dynamics.reset(idx, self.frame(), self._rngs)

    def _allocate(self, idx: np.ndarray, xy: XY) -> np.ndarray:
        """Targets ``[len(idx), n]`` of the environments ``idx`` from the positions ``xy``."""
        strategy = self.task.allocation
        args = (xy[0][idx], xy[1][idx], self.e_alive[idx])
        if strategy.sampled:  # per-env streams keep runs reproducible
            return np.concatenate([
                allocate(strategy, *(a[k:k + 1] for a in args),
                         samples=self.task.policy3_samples, rng=self._rngs[b])
                for k, b in enumerate(idx)
            ]) if len(idx) else np.zeros((0, self.n), dtype=np.int64)
        return allocate(strategy, *args)

    def observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        """Current observations ``[B, n, obs_dim]`` float32 (of the environments ``idx`` only,
        when given), from the positions the pursuers perceive."""
        frame = self.frame()
        p_xy, e_xy = self.dynamics.perceived(frame)
        p_before, e_before = self.dynamics.perceived_before(frame, (self._prev_p, self._prev_e))
        parts = (p_xy, self.p_head, self.p_turn, e_xy, self.assignment, p_before, e_before,
                 self._fresh)
        if idx is not None:
            parts = tuple(a[idx] for a in parts)
        return observe(self.task, *parts)

    # ---- one policy step ----
    def step(self, actions: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        if not self._ready:
            raise RuntimeError("call reset() before step()")
        act = check_actions(actions, (self.num_envs, self.n))
        run = self.active
        p0, e0, alive0 = self.p_pos, self.e_pos, self.e_alive
        if self.task.observe_rates:  # copies: in 3D these are views of the estimator's state
            seen0 = tuple(np.array(a, dtype=np.float64)
                          for a in self.dynamics.perceived(self.frame()))
        target0 = gather_targets(e0, self.assignment)
        motion = self._move(act, target0)
        rew, captured, collided, crashed = self._judge(p0, e0, alive0, target0, motion)
        self.p_pos, self.p_head, self.e_pos = motion.p_pos, motion.p_head, motion.e_pos
        self.p_turn = np.where(run[:, None], act, self.p_turn)
        self.e_alive = alive0 & ~captured
        self.steps = self.steps + run
        self.captures = self.captures + captured.sum(axis=1)
        self.ep_return = self.ep_return + rew
        if self.task.observe_rates:  # frozen (ended) environments keep their last observation
            self._prev_p = np.where(run[:, None, None], seen0[0], self._prev_p)
            self._prev_e = np.where(run[:, None, None], seen0[1], self._prev_e)
        self._fresh = self._fresh & ~run
        outcome, terminated, truncated = self._outcomes(run, collided, crashed)
        info: dict[str, Any] = {
            "outcome": outcome,
            "episode_steps": self.steps.copy(),
            "captures": self.captures.copy(),
            "episode_return": self.ep_return.copy(),
        }
        done = terminated | truncated
        reassign = run & ~done & (captured.any(axis=1) | (self.steps % self.task.reassign_every == 0))
        obs = self._end_step(done, reassign, info)
        info.update(self.dynamics.step_info(self.frame()))
        return obs, rew.astype(np.float32), terminated, truncated, info

    def _move(self, act: np.ndarray, target0: np.ndarray) -> Motion:
        """The dynamics' step; the environments that ended (auto_reset off) keep their state."""
        run = self.active
        if run.any():
            mo = self.dynamics.advance(self.frame(), act, target0)
        else:  # every environment has ended: nothing moves
            none = np.zeros(self.num_envs, dtype=bool)
            mo = Motion(self.p_head, self.p_pos, self.e_pos, none, none)
        return Motion(np.where(run[:, None], mo.p_head, self.p_head),
                      np.where(run[:, None, None], mo.p_pos, self.p_pos),
                      np.where(run[:, None, None], mo.e_pos, self.e_pos), mo.contact, mo.crashed)

    def _judge(self, p0: np.ndarray, e0: np.ndarray, alive0: np.ndarray, target0: np.ndarray,
               mo: Motion) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The step's rules on the swept motion ``p0 -> mo.p_pos``: reward [B, n], evaders
        captured [B, m], collisions [B] and crashes [B] (a crash with a collision is a collision)."""
        task, run = self.task, self.active
        p1, e1 = mo.p_pos, mo.e_pos
        caught = capture_matrix(p0, p1, e0, e1, alive0, task) & run[:, None, None]  # [B, n, m]
        captured = caught.any(axis=1)  # [B, m]
        collided = (collision_pairs(p0, p1, task, self.collision_distance).any(axis=1)
                    | mo.contact) & run
        crashed = mo.crashed & run & ~collided
        captor = caught.any(axis=2)
        own_taken = captured[self._rows, np.maximum(self.assignment, 0)]
        scale = task.arena_radius
        target1 = gather_targets(e1, self.assignment)
        d_before = norm2(target0 - p0) / scale
        d_after = norm2(target1 - p1) / scale
        nearest = nearest_other_distance(p1) / scale
        rew = reward(task, d_before, d_after, nearest, captor, own_taken & ~captor)
        return np.where(run[:, None], rew, 0.0), captured, collided, crashed

    def _outcomes(self, run: np.ndarray, collided: np.ndarray, crashed: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``Outcome`` [B], terminated [B], truncated [B] after the step's state update."""
        success = ~self.e_alive.any(axis=1) & run & ~collided & ~crashed
        terminated = success | collided | crashed
        truncated = (self.steps >= self.task.max_steps) & run & ~terminated
        outcome = np.full(self.num_envs, Outcome.RUNNING, dtype=np.int64)
        outcome[success] = Outcome.SUCCESS
        outcome[collided] = Outcome.COLLISION
        outcome[truncated] = Outcome.TIMEOUT
        outcome[crashed] = Outcome.CRASH
        return outcome, terminated, truncated

    def _end_step(self, done: np.ndarray, reassign: np.ndarray, info: dict[str, Any]) -> np.ndarray:
        """Restart (or freeze) the ended environments, reassign, and observe; fills ``info``'s
        ``reassignments``, ``final_obs`` and ``assignment``; returns the observations."""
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
            self.assignment[todo] = self._allocate(todo, self.dynamics.perceived(self.frame()))
            self.reassignments[idx] += 1
        info["reassignments"] = np.where(done, count_before, self.reassignments)
        obs = self.observe()
        final_obs = obs
        if restart.size:
            final_obs = obs.copy()
            final_obs[restart] = last
        info["final_obs"] = final_obs
        info["assignment"] = self.assignment.copy()
        return obs
