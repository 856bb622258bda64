"""The PPO learner (``learner = "ppo"``, ``mamtp.training.learners``): Stable-Baselines3 PPO with one
policy shared by every pursuer, through SuperSuit (the recipe of ``examples/sb3_ppo.py``, which
imports it).

The PettingZoo environment (``mamtp_mj.parallel_env``) becomes a vector environment with one
entry per pursuer (``supersuit.pettingzoo_env_to_vec_env_v1``), ``envs`` copies of it are
stacked (``supersuit.concat_vec_envs_v1``), and PPO trains one policy on every pursuer's
experience. Two details of the bridge are handled by ``SharedPursuerVecEnv``:

* SuperSuit's SB3 adapter folds terminations and truncations into one ``done`` and does not set
  ``info["TimeLimit.truncated"]``, the key PPO reads to bootstrap a timeout from
  ``info["terminal_observation"]``: without it the timeout would be learnt as a terminal state
  of value 0. The wrapper sets it on truncated, not terminated, steps.
* SuperSuit's vector environment has no ``seed()``, which ``PPO(seed=...)`` calls: the wrapper
  keeps the seed for the next reset, where copy ``k`` is reset with ``seed + k``.

A run folder holds ``ppo_shared.zip`` (the SB3 model), ``ppo.toml`` (the task and the
``[ppo]`` settings) and ``run.json``. PPO keeps no checkpoint: an interrupted run starts again.
Needs the optional extra ``sb3`` (``pip install -e .[sb3]``) to train or load a model, not to
be imported: without it those refuse in one line (:func:`require_sb3`) with the install hint.
"""

from __future__ import annotations

import importlib.util
import io
import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mamtp.training.checkpoint import CheckpointError

from mamtp_mj.config import ConfigError, Table
from mamtp_mj.files import write_bytes_atomic, write_text_atomic
from mamtp_mj.task import TaskConfig

MODEL_FILE = "ppo_shared.zip"
CONFIG_FILE = "ppo.toml"
INSTALL_HINT = "pip install -e .[sb3]"


class PPOConfigError(ConfigError):
    """A bad ``[ppo]`` value (one line)."""


@dataclass(frozen=True)
class PPOConfig:
    """The ``[ppo]`` table: SB3's PPO at its default settings but for these. ``timesteps`` are
    counted per pursuer (one step of 3 pursuers is 3 timesteps); ``envs`` environment copies
    are stepped together; ``n_steps`` (rollout steps per vector entry) and ``batch_size``
    (minibatch) are SB3's; ``threads`` torch threads."""

    timesteps: int = 200_000
    envs: int = 4
    n_steps: int = 2048
    batch_size: int = 64
    threads: int = 1

    def __post_init__(self) -> None:
        PPO_TABLE.check_types(self)
        PPO_TABLE.check(self, PPO_TABLE.field_names, lambda v: v >= 1, "must be at least 1")


PPO_TABLE = Table(PPOConfig, "ppo", PPOConfigError)
PPO_FIELDS = PPO_TABLE.field_names


class SB3Missing(ValueError):
    """PPO used without the optional extra ``sb3`` (one line, with the install hint)."""


def sb3_missing() -> str | None:
    """None when Stable-Baselines3 and SuperSuit are installed, else a one-line message."""
    missing = [m for m in ("stable_baselines3", "supersuit") if importlib.util.find_spec(m) is None]
    if not missing:
        return None
    return f"the PPO learner needs {' and '.join(missing)}: {INSTALL_HINT}"


def require_sb3() -> None:
    """Raise :class:`SB3Missing` (one line, the install hint) unless the extra is installed."""
    missing = sb3_missing()
    if missing:
        raise SB3Missing(missing)


def make_vec_env(task: TaskConfig, envs: int) -> Any:
    """``envs`` copies of the PettingZoo environment as one SB3 vector environment of
    ``envs * n_pursuers`` entries (one per pursuer)."""
    require_sb3()
    import supersuit as ss
    from supersuit.vector.sb3_vector_wrapper import SB3VecEnvWrapper

    import mamtp_mj

    class SharedPursuerVecEnv(SB3VecEnvWrapper):
        """SuperSuit's SB3 adapter with timeouts reported as truncations and a working ``seed``."""

        def __init__(self, venv: Any) -> None:
            super().__init__(venv)
            self._next_seed: int | None = None

        def seed(self, seed: int | None = None) -> list[int | None]:
            self._next_seed = seed
            return [None if seed is None else seed + k for k in range(self.num_envs)]

        def reset(self, seed: int | None = None, options: dict | None = None) -> np.ndarray:
            seed = self._next_seed if seed is None else seed
            self._next_seed = None
            observations, self.reset_infos = self.venv.reset(seed=seed, options=options)
            return observations

        def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
            return [getattr(self.venv, attr_name)] * self.num_envs  # one value for every entry

        def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
            obs, rewards, terminated, truncated, infos = self.venv.step_wait()
            terminated = np.asarray(terminated, dtype=bool)
            truncated = np.asarray(truncated, dtype=bool)
            for i, info in enumerate(infos):
                if truncated[i] or terminated[i]:
                    info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
            return obs, rewards, terminated | truncated, infos

    env = mamtp_mj.parallel_env(task=task)  # unseeded: PPO(seed=...) seeds the copies at reset
    vec = ss.pettingzoo_env_to_vec_env_v1(env)
    vec = ss.concat_vec_envs_v1(vec, envs, num_cpus=0, base_class="stable_baselines3")
    return SharedPursuerVecEnv(vec.venv)


def shared_policy(model: Any, task: TaskConfig) -> Any:
    """The trained PPO policy as the project's policy: obs ``[B, n, d]`` -> actions ``[B, n]``,
    deterministic (the mean action), observations clipped as the environment clips them."""
    from mamtp_mj.pettingzoo_env import observation_bound

    bound = observation_bound(task)

    def policy(obs: np.ndarray) -> np.ndarray:
        b, n, d = obs.shape
        flat = np.clip(obs.reshape(b * n, d), -bound, bound)
        actions, _ = model.predict(flat, deterministic=True)
        return np.asarray(actions, dtype=np.float64).reshape(b, n)

    return policy


def new_model(task: TaskConfig, cfg: PPOConfig, seed: int) -> Any:
    """An untrained SB3 PPO (``MlpPolicy``, CPU) on ``cfg.envs`` copies of the task."""
    require_sb3()
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    torch.set_num_threads(cfg.threads)
    vec = VecMonitor(make_vec_env(task, cfg.envs))
    return PPO("MlpPolicy", vec, n_steps=cfg.n_steps, batch_size=cfg.batch_size, seed=seed,
               device="cpu", verbose=0)


def train_ppo(task: TaskConfig, cfg: PPOConfig, seed: int, run_dir: str | Path) -> dict[str, Any]:
    """Train PPO from scratch into ``run_dir`` (``ppo_shared.zip``, ``ppo.toml``, ``run.json``);
    the run summary (``learner``, ``seed``, ``timesteps``, ``episodes``: None, ``wall_s``)."""
    import tomli_w

    run_dir = Path(run_dir)
    model = new_model(task, cfg, seed)
    start = time.perf_counter()
    model.learn(total_timesteps=cfg.timesteps)
    wall = time.perf_counter() - start
    model.get_env().close()
    buf = io.BytesIO()
    model.save(buf)
    write_bytes_atomic(run_dir / MODEL_FILE, buf.getvalue())
    write_text_atomic(run_dir / CONFIG_FILE, tomli_w.dumps({"task": task.to_dict(),
                                                            "ppo": PPO_TABLE.to_dict(cfg)}))
    summary = {"learner": "ppo", "seed": seed, "timesteps": int(model.num_timesteps),
               "episodes": None, "wall_s": round(wall, 2)}
    write_text_atomic(run_dir / "run.json", json.dumps(summary, indent=2))
    return summary


def trained_task(path: str | Path) -> dict[str, Any]:
    """The ``[task]`` table a PPO model was trained on: ``ppo.toml`` beside ``ppo_shared.zip``
    (or in the run folder ``path``); {} for a model saved without one (``examples/sb3_ppo.py``)."""
    import tomllib

    path = Path(path)
    config = (path if path.is_dir() else path.parent) / CONFIG_FILE
    if not config.is_file():
        return {}
    try:
        return dict(tomllib.loads(config.read_text()).get("task", {}))
    except tomllib.TOMLDecodeError as exc:
        raise CheckpointError(f"{str(config)!r} is not valid TOML: {exc}") from None


def model_path(path: str | Path) -> Path:
    """The model file ``path`` names: itself, or a run folder's ``ppo_shared.zip``."""
    path = Path(path)
    return path / MODEL_FILE if path.is_dir() else path


def load_model(path: str | Path) -> Any:
    """The SB3 PPO model of ``path`` (a model file or a PPO run folder), on the CPU. One line
    (:class:`~mamtp.training.checkpoint.CheckpointError`) for a missing or damaged model, and for
    one whose extra is not installed (:class:`SB3Missing`)."""
    path = model_path(path)
    if not path.is_file():
        raise CheckpointError(f"SB3 model {str(path)!r} does not exist")
    missing = sb3_missing()
    if missing:
        raise SB3Missing(f"{str(path)!r} is an SB3 model (a PPO policy): {missing}")
    from stable_baselines3 import PPO

    try:
        return PPO.load(str(path), device="cpu")
    except Exception:  # zipfile, json and torch raise many kinds; the reason given is ours
        raise CheckpointError(f"{str(path)!r} is an SB3 model (a PPO policy) that is truncated or "
                              "damaged") from None


def load_ppo_policy(path: str | Path, task: TaskConfig) -> Any:
    """The shared policy of a saved ``ppo_shared.zip`` (or a PPO run folder), as the project's
    policy callable; one line for a task whose observation the model does not fit."""
    rates = trained_task(path).get("observe_rates")
    if rates is not None and rates != task.observe_rates:
        raise CheckpointError(
            f"SB3 model {str(model_path(path))!r} was trained with observe_rates="
            f"{str(rates).lower()}; the task has observe_rates={str(task.observe_rates).lower()}: "
            "use the model's own task (leave out --task) or set observe_rates to match")
    model = load_model(path)
    shape = tuple(model.observation_space.shape)
    if shape != (task.obs_dim,):
        raise CheckpointError(
            f"SB3 model {str(model_path(path))!r} observes {shape[0] if shape else 0} values; the "
            f"task's pursuers observe {task.obs_dim} (n_pursuers={task.n_pursuers}, "
            f"observe_rates={str(task.observe_rates).lower()}): use the model's own task")
    return shared_policy(model, task)
