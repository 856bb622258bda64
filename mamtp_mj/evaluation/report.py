"""The evaluation report: what ``mamtp eval --json`` prints, for any caller (the CLI, sweeps).

One object that says what was run (the policy, its checkpoint, the sim, the sensors, the
seed, every task field) beside the summary of :func:`~mamtp_mj.evaluation.episodes.summarize`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.task import TaskConfig

SIMS = ("2d", "3d")
REPORT_KEYS = ("policy", "checkpoint", "sim", "sensors", "seed", "task")  # what was run


def evaluation_report(task: TaskConfig, policy: Callable, *, sim: str, episodes: int, seed: int,
                      sensors: str = "rtk", policy_name: str = "", checkpoint: str | None = None,
                      progress: bool = False, workers: int | None = None,
                      safety: str | None = None) -> dict[str, Any]:
    """Evaluate ``policy`` on ``episodes`` episodes of evaluation seed ``seed`` in ``sim``
    ("2d" or "3d", the latter with sensor preset ``sensors`` and safety filter ``safety``
    (default: :data:`mamtp_mj.sim3d.safety.DEFAULT`) over ``workers`` processes, default one
    per core); the report object (its summary names the safety filter in 3d)."""
    if sim not in SIMS:
        raise ValueError(f"sim={sim!r} is not allowed: one of {', '.join(SIMS)}")
    if sim == "3d":
        from mamtp_mj.evaluation.eval3d import evaluate_3d
        from mamtp_mj.sim3d.quadrotors import SimConfig

        sim_config = None if safety is None else SimConfig(safety=safety)
        summary = evaluate_3d(task, policy, episodes, seed=seed, sensors=sensors, progress=progress,
                              workers=workers, sim=sim_config)
    else:
        summary = evaluate_2d(task, policy, episodes, seed=seed, progress=progress)
    return {"policy": policy_name, "checkpoint": checkpoint, "sim": sim,
            "sensors": sensors if sim == "3d" else None, "seed": seed, "task": task.to_dict(),
            **summary}
