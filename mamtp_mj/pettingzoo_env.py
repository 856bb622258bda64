"""PettingZoo ``ParallelEnv`` wrapper of one pursuit environment (agents ``pursuer_0`` ...)."""

from __future__ import annotations

from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from gymnasium import logger, spaces
from pettingzoo import ParallelEnv

from mamtp_mj.rules.events import OUTCOME_NAMES, Outcome
from mamtp_mj.task import RATE_ENTRIES, TaskConfig, load_task

OBS_BOUND = 2.0  # every paper observation entry lies in [-2, 2]: lengths over R, angles over pi
RENDER_MODES = ("rgb_array",)


def observation_bound(task: TaskConfig) -> np.ndarray:
    """``[obs_dim]`` bound of each observation entry's magnitude: 2 for the paper's entries;
    with ``observe_rates`` pi / w_max for the LOS rate (a wrapped angle change over w_max) and
    1 + relative speed for the range rate (both speeds over the pursuer's, closing or opening).
    The wrapper clips to these bounds (the 3D estimate can stray past them by its noise)."""
    bound = np.full(task.obs_dim, OBS_BOUND, dtype=np.float32)
    if task.observe_rates:
        bound[-RATE_ENTRIES:] = [np.pi / task.max_turn_per_step, 1.0 + task.relative_speed]
    return bound


def _copy_seed(root: int | None, path: tuple[int, ...]) -> int:
    """The integer seed of the copy at ``path`` (its index among the copies of its original, of
    the original's original, ...) of an environment last seeded ``root``; fresh OS entropy when
    ``root`` is None."""
    if root is None:
        return int(np.random.SeedSequence().entropy)
    state = np.random.SeedSequence(int(root), spawn_key=(0x636F7079, *path)).generate_state(2, np.uint64)
    return int(state[0]) << 64 | int(state[1])


class PursuitParallelEnv(ParallelEnv):
    """One pursuit environment (2D, or 3D in MuJoCo) with the PettingZoo parallel API.

    Each pursuer observes its ``8 + 2(n-1)`` vector (2 more with ``observe_rates``) and acts
    with one value in [-1, 1] (its heading rate over the maximum); all pursuers end together.
    ``step`` needs one action for each agent in ``agents``, no more and no fewer.

    Seeding: ``reset(seed=s)`` always starts the same episodes; ``reset()`` continues the
    environment's own random stream. A copy (``copy.deepcopy``, pickle, cloudpickle: how
    SuperSuit's vector environments make theirs) does not replay its original's stream: unless
    it is reset with a seed, its first ``reset()`` starts a stream of its own, derived from the
    original's last seed and the copy's index when the original was seeded (reproducible), from
    fresh OS entropy otherwise.
    """

    metadata = {"name": "mamtp_pursuit_v0", "render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, task: TaskConfig | str | Path | None = None, seed: int | None = None, sim: str = "2d",
                 render_mode: str | None = None, render_size: tuple[int, int] = (640, 480),
                 camera: str = "top", **sim_kwargs: Any) -> None:
        if sim not in ("2d", "3d"):
            raise ValueError(f"sim={sim!r} is not allowed: '2d' or '3d'")
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={render_mode!r} is not allowed: None or "
                             f"{', '.join(repr(m) for m in RENDER_MODES)}")
        if camera not in ("top", "chase"):
            raise ValueError(f"camera={camera!r} is not allowed: 'top' or 'chase'")
        self.task = _task_of(task)
        self.sim = sim
        self.render_mode = render_mode
        self.render_size = (int(render_size[0]), int(render_size[1]))
        self.camera = camera
        self.metadata = {**type(self).metadata, "render_fps": round(1.0 / self.task.dt)}
        self._sim_kwargs = sim_kwargs
        self.possible_agents = [f"pursuer_{i}" for i in range(self.task.n_pursuers)]
        self.agents: list[str] = []
        self._bound = observation_bound(self.task)
        self.observation_spaces = {
            a: spaces.Box(-self._bound, self._bound, dtype=np.float32) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
                              for a in self.possible_agents}
        self._seed_root = seed  # the last seed given (constructor or reset), None if never
        self._copy_path: tuple[int, ...] = ()  # index of this copy among its original's copies ...
        self._copies = 0  # copies made of this environment so far
        self._reseed = False  # a copy not reset with a seed yet: draw a stream of its own first
        self._outcome = "running"
        self._view: Any = None  # the renderer (made at the first render(), never copied)
        self._trail: deque = deque(maxlen=_trail_steps(self.task) + 1)
        self._env = self._make(seed)

    def _make(self, seed: int | None):
        if self.sim == "2d":
            from mamtp_mj.sim2d.pursuit2d import Pursuit2D

            return Pursuit2D(self.task, num_envs=1, seed=seed, auto_reset=False)
        from mamtp_mj.sim3d.pursuit3d import Pursuit3D

        visual = {"visual": self.render_mode is not None}  # the renderer draws env.model
        return Pursuit3D(self.task, seed=seed, **{**visual, **self._sim_kwargs})

    # ---- copies ----
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_copy_path"] = (*self._copy_path, self._copies)
        state["_copies"] = 0
        state["_reseed"] = True
        state["_view"] = None
        self._copies += 1
        return state

    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    def _obs_dict(self, obs: np.ndarray) -> dict[str, np.ndarray]:
        clipped = np.clip(obs[0], -self._bound, self._bound)
        return {a: clipped[i] for i, a in enumerate(self.possible_agents)}

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is None and self._reseed:
            seed = _copy_seed(self._seed_root, self._copy_path)
        elif seed is not None:
            self._seed_root = int(seed)
        self._reseed = False
        obs = self._env.reset(seed=seed)
        self.agents = list(self.possible_agents)
        self._outcome = "running"
        self._trail.clear()
        self._remember()
        if self._view is not None:
            self._view.clear()
        return self._obs_dict(obs), {a: {} for a in self.agents}

    def _actions(self, actions: dict[str, Any]) -> np.ndarray:
        """``[1, n]`` actions from the dict; refuses missing, unknown or ill-shaped entries."""
        if not self.agents:
            raise RuntimeError("no agent is live: call reset() first (after reset() or after the "
                               "episode ended)")
        if not isinstance(actions, dict):
            raise ValueError(f"actions must be a dict from agent name to action, got "
                             f"{type(actions).__name__}")
        unknown = sorted(set(actions) - set(self.possible_agents), key=str)
        if unknown:
            raise ValueError(f"actions for unknown agents {unknown}; expected one for each of "
                             f"{self.agents}")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for agents {missing}; expected one for each of {self.agents}")
        act = np.zeros((1, len(self.possible_agents)))
        for i, a in enumerate(self.possible_agents):
            act[0, i] = _one_action(a, actions[a])[0]
        return act

    def step(self, actions: dict[str, Any]):
        act = self._actions(actions)
        obs, rew, term, trunc, info = self._env.step(act)
        outcome = OUTCOME_NAMES[Outcome(int(info["outcome"][0]))]
        ended = bool(term[0] or trunc[0])
        obs = info["final_obs"] if ended else obs
        agents = self.agents
        observations = self._obs_dict(obs)
        rewards = {a: float(rew[0, i]) for i, a in enumerate(self.possible_agents) if a in agents}
        terminations = {a: bool(term[0]) for a in agents}
        truncations = {a: bool(trunc[0]) for a in agents}
        infos = {a: {"outcome": outcome, "target": int(info["assignment"][0, i])}
                 for i, a in enumerate(self.possible_agents) if a in agents}
        self._remember()
        if ended:
            self.agents = []
            self._outcome = outcome
            self._env.last_outcome = outcome  # the 3D frames' caption reads it
        return ({a: observations[a] for a in agents}, rewards, terminations, truncations, infos)

    # ---- rendering ----
    def _remember(self) -> None:
        if self.render_mode is not None and self.sim == "2d":
            self._trail.append((self._env.p_pos[0].copy(), self._env.e_pos[0].copy()))

    def render(self) -> np.ndarray | None:
        """With ``render_mode="rgb_array"``: the current state as an RGB frame ``[H, W, 3]``
        uint8 (``render_size`` = (W, H)): a matplotlib top view in 2D, MuJoCo's ``camera`` view
        in 3D (offscreen, ``MUJOCO_GL``), with trails, assignments and a caption. Without a
        render mode: a warning, and None."""
        if self.render_mode is None:
            logger.warn("You are calling render method without specifying any render mode. Pass "
                        "render_mode='rgb_array' to parallel_env(...) to get frames.")
            return None
        if not self.agents and self._outcome == "running":
            raise RuntimeError("call reset() before render()")
        if self._view is None:
            self._view = _TopView2D(self.task, self.render_size) if self.sim == "2d" else _View3D(
                self.task, self.camera, self.render_size)
        if self.sim == "2d":
            return self._view.draw(self._env, self._trail, self._outcome)
        return self._view.draw(self._env)

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None


def _task_of(task: TaskConfig | str | Path | None) -> TaskConfig:
    """The task given: a :class:`TaskConfig`, a task TOML file or a preset name (as the command
    line's ``--task``), or None for the default task; anything else is a one-line ValueError."""
    if task is None:
        return TaskConfig()
    if isinstance(task, TaskConfig):
        return task
    if isinstance(task, (str, Path)):
        return load_task(task)  # a TaskError (a ValueError) naming a missing file or preset
    raise ValueError(f"task={task!r:.60} is not allowed: a TaskConfig, a task TOML file or a "
                     "preset name (configs/)")


def _one_action(agent: str, action: Any) -> np.ndarray:
    """``action`` as a float64 array of shape (1,), the action space's; None, a value that is
    not a number, or another shape (a bare float, (1, 1)) is a one-line ValueError naming the
    agent (NaN and infinity are the simulator's to refuse)."""
    if action is None:
        raise ValueError(f"the action of {agent} is None: one value in [-1, 1] of shape (1,) "
                         "is expected")
    try:
        value = np.asarray(action, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"the action of {agent} is not a number ({type(action).__name__} "
                         f"{action!r:.40}): one value in [-1, 1] of shape (1,) is expected") from None
    if value.shape != (1,):
        raise ValueError(f"the action of {agent} has shape {value.shape}: one value in [-1, 1] "
                         "of shape (1,) is expected")
    return value


def _trail_steps(task: TaskConfig) -> int:
    from mamtp_mj.evaluation.render import TRAIL_SECONDS

    return int(round(TRAIL_SECONDS / task.dt))


class _TopView2D:
    """The current state of a 2D environment as a frame of ``render.TopView`` (the figure of
    ``mamtp render --sim 2d``, kept between calls)."""

    def __init__(self, task: TaskConfig, size: tuple[int, int]) -> None:
        from mamtp_mj.evaluation.render import TopView

        self.task = task
        self.view = TopView(task, size)

    def clear(self) -> None:
        pass  # the trail is kept by the environment

    def draw(self, env, trail: deque, outcome: str) -> np.ndarray:
        p_hist = np.stack([p for p, _ in trail])
        e_hist = np.stack([e for _, e in trail])
        caption = (f"t = {int(env.steps[0]) * self.task.dt:5.1f} s   captures "
                   f"{int(env.captures[0])}/{self.task.n_evaders}   outcome: {outcome}")
        return self.view.draw(env.p_pos[0], env.p_head[0], env.e_pos[0], env.e_alive[0],
                              env.assignment[0], p_hist, e_hist, caption)

    def close(self) -> None:
        self.view.close()


class _View3D:
    """The current state of a MuJoCo environment through ``render.MujocoVideo`` (one frame per
    call; its trail holds the last few seconds of calls)."""

    def __init__(self, task: TaskConfig, camera: str, size: tuple[int, int]) -> None:
        from mamtp_mj.evaluation.render import MujocoVideo, check_gl

        check_gl()
        self._frames: list[np.ndarray] = []
        self.video = MujocoVideo(camera=camera, fps=1.0 / task.dt, size=size, sink=self._frames.append)

    def clear(self) -> None:
        self.video._trail = []

    def draw(self, env) -> np.ndarray:
        self.video._next = 0.0  # draw now, whatever the simulated time
        self.video(env)
        return self._frames.pop()

    def close(self) -> None:
        self.video.close()


def parallel_env(task: TaskConfig | str | Path | None = None, seed: int | None = None, sim: str = "2d",
                 render_mode: str | None = None, **sim_kwargs: Any) -> PursuitParallelEnv:
    """A PettingZoo ``ParallelEnv`` of one pursuit environment, agents ``pursuer_0`` ...

    ``task``: the task: a :class:`~mamtp_mj.task.TaskConfig`, a task TOML file or a preset name
    from ``configs/`` (as ``mamtp eval --task``), or None for ``TaskConfig()``, the paper's 3v3
    repulsive task; an unknown name is a one-line ValueError.
    ``seed``: the seed of its random stream (fresh OS entropy when None); ``reset(seed=s)``
    reseeds, and copies draw their own episodes (see :class:`PursuitParallelEnv`).
    ``sim``: which simulator steps it:

    * ``"2d"`` (default): the fast planar model, :class:`~mamtp_mj.sim2d.pursuit2d.Pursuit2D`
      (numpy only, thousands of steps per second).
    * ``"3d"``: the same task flown by quadrotors in MuJoCo,
      :class:`~mamtp_mj.sim3d.pursuit3d.Pursuit3D` (500 Hz physics, a tracking controller and a
      state estimator: far slower per step). It takes, as keywords (``sim_kwargs``),
      ``sensors`` (``"rtk"`` by default, ``"ideal"`` for the exact state, ``"degraded"``) and
      ``sim`` (a :class:`~mamtp_mj.sim3d.pursuit3d.SimConfig`). It needs the ``mujoco``
      package, and its rendering an offscreen OpenGL backend (``MUJOCO_GL``: egl, the default,
      or osmesa; set before MuJoCo is first imported).

    ``render_mode``: None or ``"rgb_array"``: ``render()`` then returns the current state as a
    frame ``[H, W, 3]`` uint8 (a matplotlib top view in 2D, MuJoCo's camera in 3D). Keywords
    ``render_size`` = (W, H), (640, 480) by default, and ``camera`` (3D: ``"top"`` or
    ``"chase"``) set its look.
    """
    return PursuitParallelEnv(task=task, seed=seed, sim=sim, render_mode=render_mode, **sim_kwargs)
