"""Evaluation of a deterministic policy on the 2D model: per-episode records and the JSON summary.

Episode ``e`` of an evaluation with seed ``s`` starts from the state drawn by the generator of
``episode_seed(s, e)``, whatever the number of environments stepped together, so 2D and 3D
evaluations (and runs with another ``num_envs``) see the same episodes.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mamtp_mj.rules.events import OUTCOME_NAMES, Outcome
from mamtp_mj.sim2d.pursuit2d import Pursuit2D
from mamtp_mj.task import TaskConfig

Policy = Callable[[np.ndarray], np.ndarray]


def episode_seed(seed: int, episode: int) -> int:
    """The integer seed of episode ``episode`` of an evaluation seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(episode)]).generate_state(1)[0])


def run_episodes_2d(
    task: TaskConfig,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    num_envs: int = 64,
    progress: Callable[[int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run ``episodes`` episodes; one record per episode (outcome, steps, captures, returns)."""
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is not allowed: must be at least 1")
    records: list[dict[str, Any]] = []
    for start in range(0, episodes, num_envs):
        ids = list(range(start, min(start + num_envs, episodes)))
        env = Pursuit2D(task, num_envs=len(ids), auto_reset=False)
        obs = env.reset(seed=[episode_seed(seed, e) for e in ids])
        outcome = np.zeros(len(ids), dtype=np.int64)
        while env.active.any():
            before = env.active.copy()
            obs, _, _, _, info = env.step(policy(obs))
            ended = before & ~env.active
            outcome[ended] = info["outcome"][ended]
            if progress is not None and ended.any():
                progress(int(ended.sum()))
        records.extend(episode_record(env, k, e, int(outcome[k])) for k, e in enumerate(ids))
    return records


def episode_record(env: Pursuit2D, k: int, episode: int, outcome: int, **extra: Any
                   ) -> dict[str, Any]:
    """The record of environment ``k``'s finished episode (outcome, steps, captures, returns)."""
    return {
        "episode": int(episode),
        "outcome": OUTCOME_NAMES[Outcome(outcome)],
        "steps": int(env.steps[k]),
        "captures": int(env.captures[k]),
        "reassignments": int(env.reassignments[k]),
        "return": [float(x) for x in env.ep_return[k]],
        **extra,
    }


def _mean(values: Sequence[float]) -> float | None:
    return float(np.mean(values)) if len(values) else None


def summarize(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The evaluation JSON: rates, mean steps of successes, per-pursuer mean return, and more."""
    n_ep = len(records)
    outcomes = [r["outcome"] for r in records]
    success_steps = [r["steps"] for r in records if r["outcome"] == "success"]
    returns = np.array([r["return"] for r in records])
    per_pursuer = returns.mean(axis=0)
    spread = float((per_pursuer.max() - per_pursuer.min()) / abs(per_pursuer.mean())) if (
        abs(per_pursuer.mean()) > 0) else None
    rate = {name: outcomes.count(name) / n_ep for name in OUTCOME_NAMES.values()}
    return {
        "episodes": n_ep,
        "success_rate": rate["success"],
        "mean_steps_success": _mean(success_steps),
        "collision_rate": rate["collision"],
        "timeout_rate": rate["timeout"],
        "crash_rate": rate["crash"],
        "mean_steps": _mean([r["steps"] for r in records]),
        "mean_captures": _mean([r["captures"] for r in records]),
        "per_pursuer_return": [float(x) for x in per_pursuer],
        "return_spread": spread,
    }


def evaluate_2d(
    task: TaskConfig,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    num_envs: int = 64,
    progress: bool = False,
) -> dict[str, Any]:
    """Evaluate ``policy`` for ``episodes`` 2D episodes; the JSON summary of ``summarize``."""
    return summarize(run_episodes_2d_bar(task, policy, episodes, seed, progress=progress,
                                         num_envs=num_envs))


def run_episodes_2d_bar(task: TaskConfig, policy: Policy, episodes: int, seed: int = 0, *,
                        progress: bool = False, num_envs: int = 64) -> list[dict[str, Any]]:
    """:func:`run_episodes_2d`, with a progress bar over the episodes if ``progress``."""
    if not progress:
        return run_episodes_2d(task, policy, episodes, seed, num_envs)
    from tqdm import tqdm

    with tqdm(total=episodes, desc="eval 2d", unit="ep", leave=False) as bar:
        return run_episodes_2d(task, policy, episodes, seed, num_envs, progress=bar.update)


def nan_to_none(value: Any) -> Any:
    """JSON-safe copy: NaN and infinity become None (null)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: nan_to_none(v) for k, v in value.items()}
    if isinstance(value, list):
        return [nan_to_none(v) for v in value]
    return value
