"""The time estimate of a sweep (``mamtp sweep`` and ``mamtp experiment`` print it before any
work): the CPU seconds of each unit (training, its evaluations and snapshots) and of each cell's
scripted baselines, from rates measured on this project's 2-core machine (one thread, CPU time).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from mamtp.sweep.spec import Learner, Sweep
from mamtp.training.learners import learner
from mamtp_mj.evaluation.eval3d import episodes_per_s

TRAIN_S_PER_STEP_3V3 = 0.49e-3  # s per environment step, updates included (3v3_matd3 settings)
TRAIN_S_PER_STEP_6V6 = 0.83e-3  # the same at 6v6
STEPS_PER_EPISODE_PER_PURSUER = 80  # training episodes average 240 steps at 3v3 (capped below)
# the paper's learners (no prior) run longer episodes, the PN / encircle residuals shorter: the
# ratio of measured to modelled unit time over the 99 quick units of Fig. 9 to 12 run first
FROM_SCRATCH_STEPS_FACTOR = 1.6
WITH_PRIOR_STEPS_FACTOR = 0.85
EVAL2D_S_PER_STEP_3V3 = 36e-6  # evaluate_2d with a trained actor (shipped policy, 500 episodes)
PPO_S_PER_TIMESTEP = 70.0 / 122_880  # examples/README.md: 122,880 timesteps in 70 s of CPU
# the training cost per environment step at batch 1024 over batch 256 (3v3_matd3 settings, 256
# episodes each, measured back to back here); the updates' share grows linearly with the batch
BATCH_1024_OVER_256 = 2.74
UPDATE_SHARE_AT_256 = (BATCH_1024_OVER_256 - 1.0) / 3.0
SIDE_BY_SIDE_SPEEDUP_MAX = 1.37  # README: seed_batch_speedup_4 (seeds of a cell side by side)
UNIT_OVERHEAD_S = 3.0  # per unit: imports, plots, files (the smoke profile, measured here)


def _scale(n: int, at_3: float, at_other: float, other: int) -> float:
    """A power law in the team size through (3, at_3) and (other, at_other)."""
    return at_3 * (n / 3) ** (math.log(at_other / at_3) / math.log(other / 3))


def _steps(cell: Any) -> float:
    """Modelled steps per training or evaluation episode of ``cell`` (capped at max_steps)."""
    steps = STEPS_PER_EPISODE_PER_PURSUER * cell.task.n_pursuers
    steps *= LEARNER_COSTS[cell.learner].steps_factor(cell)
    return min(cell.task.max_steps, steps)


def _matd3_steps_factor(cell: Any) -> float:
    prior = cell.train.pn_prior or cell.train.encircle_prior
    return WITH_PRIOR_STEPS_FACTOR if prior else FROM_SCRATCH_STEPS_FACTOR


def _matd3_train_s(sweep: Sweep, cell: Any) -> float:
    s = sweep.settings
    per_step = _scale(cell.task.n_pursuers, TRAIN_S_PER_STEP_3V3, TRAIN_S_PER_STEP_6V6, 6)
    seeds = len(s.seeds)
    speedup = min(SIDE_BY_SIDE_SPEEDUP_MAX, 1 + 0.15 * (seeds - 1)) if s.side_by_side else 1.0
    return cell.train.episodes * _steps(cell) * per_step * _batch_factor(cell) / speedup


def _batch_factor(cell: Any) -> float:
    """Training cost per step at the cell's batch over that at the measured batch 256."""
    return 1.0 + UPDATE_SHARE_AT_256 * (cell.train.batch_size / 256 - 1.0)


@dataclass(frozen=True)
class LearnerCost:
    """One learner's cost model: the factor on the modelled steps of its cells' episodes, the
    CPU seconds of one unit's training, and the number of snapshots one unit evaluates."""

    steps_factor: Callable[[Any], float]
    train_s: Callable[[Sweep, Any], float]
    snapshots: Callable[[Any], int]


# every learner of mamtp.training.learners has one (test_experiments checks it)
LEARNER_COSTS = {
    Learner.MATD3: LearnerCost(_matd3_steps_factor, _matd3_train_s,
                               lambda cell: cell.train.episodes // cell.train.eval_every + 1),
    Learner.PPO: LearnerCost(lambda cell: 1.0, lambda sweep, cell: cell.ppo.timesteps * PPO_S_PER_TIMESTEP,
                             lambda cell: 0),
}


def _eval_s(cell: Any, episodes_2d: int, episodes_3d: int, sims: Sequence[str]) -> float:
    n = cell.task.n_pursuers
    out = 0.0
    if "2d" in sims:
        out += episodes_2d * _steps(cell) * EVAL2D_S_PER_STEP_3V3 * (n / 3) ** 0.7
    if "3d" in sims:
        out += episodes_3d / episodes_per_s(n, cell.task.dt)  # one process (mamtp bench mujoco)
    return out


def unit_cost_s(sweep: Sweep, cell: Any) -> float:
    """Estimated CPU seconds of one unit of ``cell``: training, its evaluations, snapshots."""
    s = sweep.settings
    cost = LEARNER_COSTS[cell.learner]
    train = cost.train_s(sweep, cell)
    policies = sum(role != "best" or s.evaluate_best for role in learner(cell.learner).policies)
    snapshots = cost.snapshots(cell) if s.snapshots else 0
    evaluate = policies * _eval_s(cell, s.episodes_2d, s.episodes_3d, s.evaluate)
    evaluate += snapshots * _eval_s(cell, s.episodes_2d, s.episodes_3d, s.snapshots)
    return UNIT_OVERHEAD_S + train + evaluate


def baseline_cost_s(sweep: Sweep, cell: Any) -> float:
    """Estimated CPU seconds of a cell's scripted baselines (once per cell)."""
    names = sweep.settings.baselines if cell.baselines is None else cell.baselines
    s = sweep.settings
    return len(names) * _eval_s(cell, s.episodes_2d, s.episodes_3d, s.evaluate)


def pending_cost_s(sweep: Sweep, cells: Sequence[Any]) -> float:
    """Estimated CPU seconds of the pending units (one entry in ``cells`` per unit, its cell)
    and of their cells' baselines (once per cell)."""
    distinct = {cell.id: cell for cell in cells}
    return (sum(unit_cost_s(sweep, cell) for cell in cells)
            + sum(baseline_cost_s(sweep, cell) for cell in distinct.values()))


def duration(seconds: float, kind: str = "") -> str:
    """A rough duration for a person: ``under 1 minute``, ``N minutes`` or ``H.H hours``
    (``kind``: a prefix of the unit, e.g. ``core-``)."""
    if seconds < 60:
        return f"under 1 {kind}minute"
    if seconds < 3600:
        minutes = round(seconds / 60)
        return f"{minutes} {kind}minute{'' if minutes == 1 else 's'}"
    return f"{seconds / 3600:.1f} {kind}hours"


def estimate_text(cost_s: float, workers: int, address: str | None) -> str:
    """``estimated C core-hours, about W on N workers`` (``on the cluster`` with an address):
    the CPU time ``cost_s`` (s) and the wall time it takes spread over ``workers`` cores."""
    wall = cost_s / max(1, workers)
    where = ("on the cluster" if address else
             f"{'about ' if wall >= 60 else ''}{duration(wall)} on {workers} workers")
    return f"estimated {duration(cost_s, 'core-')}, {where}"
