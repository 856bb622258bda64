"""DAO's engaged fraction: the share of a DAO-MATD3 run's training updates made while DAO's
leader acted.

Algorithm 1 (``training/run.py``: ``record_step``) picks its first leader at the first
environment step where the replay buffer is full and ``dao_epsilon`` episodes have ended;
from then on one leader's actor acts for every pursuer (a leader, once picked, is only ever
replaced by another). A short training may never fill the buffer, and then DAO-MATD3 is plain
MATD3. The fraction is derived from the run folder alone, as every run at the project's main
branch writes it: its ``config.toml`` (``[train]``: ``num_envs``, ``replay_size``,
``batch_size``, ``warmup_steps``, ``updates_per_step``, ``dao_epsilon``, ``eval_every``,
``dao_leader_pick``) and its ``metrics.csv`` (``episode``, ``env_steps``, ``updates`` of each
evaluation; the last is the run's end):

- environment step j (1, 2, ...) stores ``num_envs`` transitions, so the buffer holds
  ``min(j * num_envs, replay_size)``, full from step ``ceil(replay_size / num_envs)``;
- the updates owed after step j follow ``updates_due`` exactly (a credit of ``num_envs *
  updates_per_step`` per step once the buffer holds ``max(batch_size, warmup_steps)``);
- whether ``dao_epsilon`` episodes had ended when the buffer filled: every environment ends an
  episode at least every ``max_steps`` steps (``[task]``), and the evaluations give the
  episodes at their steps; else the step at which they have ended is read from them: an
  evaluation runs at the first step where the episode count reaches a multiple of
  ``eval_every``, so when ``eval_every`` divides ``dao_epsilon`` the first evaluation at or past
  ``dao_epsilon`` episodes is that step;
- with ``dao_leader_pick = "returns"`` (Algorithm 1) the leader is picked before the step's
  updates, with ``"evaluated"`` after them.
"""

from __future__ import annotations

import csv
import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DAO = "dao-matd3"


class EngagedError(ValueError):
    """A run whose engaged fraction cannot be derived (one line naming why)."""


@dataclass(frozen=True)
class Schedule:
    """The parts of a run's ``[train]`` table that decide its updates and its first leader."""

    num_envs: int
    replay_size: int
    batch_size: int
    warmup_steps: int
    updates_per_step: float
    dao_epsilon: int
    eval_every: int
    pick_after_updates: bool  # dao_leader_pick = "evaluated": picked after the step's updates

    @classmethod
    def of(cls, train: dict[str, Any]) -> Schedule:
        return cls(int(train["num_envs"]), int(train["replay_size"]), int(train["batch_size"]),
                   int(train["warmup_steps"]), float(train["updates_per_step"]),
                   int(train["dao_epsilon"]), int(train["eval_every"]),
                   train.get("dao_leader_pick", "returns") == "evaluated")

    @property
    def full_step(self) -> int:
        """The first environment step after which the replay buffer is full."""
        return math.ceil(self.replay_size / self.num_envs)

    def updates_through(self, step: int) -> int:
        """The gradient updates made by the end of environment step ``step`` (``updates_due``'s
        credit, replayed)."""
        start = max(self.batch_size, self.warmup_steps)
        credit, due = 0.0, 0
        for j in range(1, step + 1):
            if min(j * self.num_envs, self.replay_size) < start:
                continue
            credit += self.num_envs * self.updates_per_step
            while credit >= 1.0:
                due += 1
                credit -= 1.0
        return due


def read_evaluations(path: Path) -> list[tuple[int, int, int]]:
    """(episode, env_steps, updates) of every evaluation in a ``metrics.csv``."""
    with open(path, newline="") as fh:
        return [(int(float(r["episode"])), int(float(r["env_steps"])), int(float(r["updates"])))
                for r in csv.DictReader(fh)]


def first_leader_step(s: Schedule, evals: list[tuple[int, int, int]], max_steps: int
                      ) -> int | None:
    """The environment step at which the run's first leader was picked (None: never). By step
    j every environment has ended at least ``j // max_steps`` episodes (an episode lasts at
    most ``max_steps`` steps): a lower bound on the episodes, beside the evaluations'."""
    last_step = evals[-1][1] // s.num_envs
    if last_step < s.full_step or evals[-1][0] < s.dao_epsilon:
        return None
    if s.num_envs * (s.full_step // max_steps) >= s.dao_epsilon or any(
            ep >= s.dao_epsilon and steps <= s.full_step * s.num_envs for ep, steps, _ in evals):
        return s.full_step  # epsilon episodes had ended when the buffer filled
    if s.dao_epsilon % s.eval_every:
        raise EngagedError(f"dao_epsilon={s.dao_epsilon} is not a multiple of eval_every="
                           f"{s.eval_every}: the step of its first leader is not in metrics.csv")
    crossing = next(steps for ep, steps, _ in evals if ep >= s.dao_epsilon)
    return crossing // s.num_envs


def engaged_fraction(run_dir: str | Path) -> float | None:
    """The share of the run's updates made under DAO's leader (0.0: the leader never acted;
    None: a run that is not DAO-MATD3 or has no update). A one-line :class:`EngagedError` for a
    run folder without its files or whose updates disagree with its schedule."""
    run_dir = Path(run_dir)
    config, metrics = run_dir / "config.toml", run_dir / "metrics.csv"
    if not config.is_file() or not metrics.is_file():
        raise EngagedError(f"{str(run_dir)!r} has no config.toml and metrics.csv")
    tables = tomllib.loads(config.read_text())
    train = tables.get("train", {})
    if train.get("algo") != DAO:
        return None
    s, evals = Schedule.of(train), read_evaluations(metrics)
    if not evals:
        raise EngagedError(f"{str(metrics)!r} has no evaluation")
    total = evals[-1][2]
    if s.updates_through(evals[-1][1] // s.num_envs) != total:
        raise EngagedError(f"{str(metrics)!r}: {total} updates, not what its schedule makes")
    if total == 0:
        return None
    step = first_leader_step(s, evals, int(tables.get("task", {}).get("max_steps", 10**9)))
    if step is None:
        return 0.0
    before = s.updates_through(step if s.pick_after_updates else step - 1)
    return (total - before) / total


def cell_fractions(folder: Path, cells: dict[str, dict[str, Any]],
                   rows: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """``{cell: {"per_seed": {seed: fraction}, "mean"}}`` of every DAO cell with finished rows
    in the sweep folder ``folder`` (a seed whose run files are gone: None)."""
    out: dict[str, dict[str, Any]] = {}
    for row in sorted(rows, key=lambda r: (r["cell"], r["seed"])):
        cell = cells[row["cell"]]
        if cell.get("learner", "matd3") != "matd3" or cell.get("train", {}).get("algo") != DAO:
            continue  # a PPO cell keeps the file's train table but trains no DAO
        run_dir = folder / "runs" / row["cell"] / f"seed{row['seed']}"
        try:
            fraction = engaged_fraction(run_dir)
        except EngagedError:
            fraction = None
        out.setdefault(row["cell"], {"per_seed": {}})["per_seed"][str(row["seed"])] = (
            None if fraction is None else round(fraction, 6))
    for entry in out.values():
        known = [f for f in entry["per_seed"].values() if f is not None]
        entry["mean"] = round(sum(known) / len(known), 6) if known else None
    return out
