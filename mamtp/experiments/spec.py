"""The figures and the profiles of ``mamtp experiment`` (its time estimate: ``mamtp.sweep.cost``).

A figure is a sweep file of ``configs/experiments/`` (``figN.toml``, the paper profile as it
stands) and how to draw it: its x axis (a cell field, or the training episode for the curves
of Fig. 10 and 11). A profile scales every figure's budget: ``smoke`` (every pipeline, tiny),
``quick`` (all six figures, 3 seeds, both sims in at most 6 hours on a 2-core machine) and
``paper`` (the paper's training budget, for a Ray cluster).
"""

from __future__ import annotations

import tomllib
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

from mamtp.sweep.cost import (  # noqa: F401  (the cost model, re-exported from the sweep layer)
    LEARNER_COSTS,
    LearnerCost,
    _eval_s,
    _steps,
    baseline_cost_s,
    unit_cost_s,
)
from mamtp.sweep.spec import Sweep, build_sweep, grid_fields
from mamtp_mj.task import LARGE_TEAM

EPISODE = "episode"  # the x field of the curves over training (Fig. 10 and 11)
TEAM = "pursuers n = evaders m"
SPEED = "relative speed (evader speed / pursuer speed)"


@dataclass(frozen=True)
class Figure:
    """One figure: its sweep file ``configs/experiments/<name>.toml``, its x axis (a cell field
    or :data:`EPISODE`) with its label, and whether it has the per-pursuer return panel."""

    name: str
    title: str
    x_field: str
    x_label: str
    returns: bool = False

    @property
    def file(self) -> Path:
        return Path(str(resources.files("mamtp.configs"))) / "experiments" / f"{self.name}.toml"

    @property
    def curves(self) -> bool:
        """Curves over training (x = the training episode), not points over a grid."""
        return self.x_field == EPISODE


FIGURES = {f.name: f for f in (
    Figure("fig7", "Fig. 7: team size, relative speed 0.8", "task.n_pursuers", TEAM),
    Figure("fig8", "Fig. 8: large teams (n > 6 parameters), relative speed 0.8", "task.n_pursuers",
           TEAM),
    Figure("fig9", "Fig. 9: relative speed, 3v3", "task.relative_speed", SPEED),
    Figure("fig10", "Fig. 10: each pursuer's return over training, 3v3 at 1.0", EPISODE,
           "training episode", returns=True),
    Figure("fig11", "Fig. 11: steps over training, 3v3 at 1.0", EPISODE, "training episode"),
    Figure("fig12", "Fig. 12: ablation over relative speed, 3v3", "task.relative_speed", SPEED),
)}

PAPER_FILE = "paper.toml"  # the paper profile's one sweep, for Figs. 10 to 12
SMOKE_TRAIN = {"episodes": 4, "batch_size": 32, "replay_size": 300, "hidden": [16], "num_envs": 2,
               "warmup_steps": 16, "eval_every": 4, "eval_episodes": 2, "checkpoint_every": 2}


@dataclass(frozen=True)
class Profile:
    """A budget for every figure. ``episodes`` / ``episodes_large``: training episodes per run
    for n <= 6 / n > 6 (None: the file's, the paper's); ``episodes_2d`` / ``episodes_3d``:
    evaluation episodes per point and seed; ``ppo_timesteps``; ``curve_points``: evaluations
    over a training of the curve figures (None: the file's ``eval_every``); ``x_points``: 2
    keeps the first and last x only; ``task`` / ``train`` / ``ppo``: fields over every cell."""

    name: str
    summary: str
    seeds: tuple[int, ...] = (0, 1, 2)
    episodes: int | None = None
    episodes_large: int | None = None
    episodes_2d: int | None = None
    episodes_3d: int | None = None
    ppo_timesteps: int | None = None
    curve_points: int | None = None
    x_points: int | None = None
    task: dict[str, Any] = field(default_factory=dict)
    train: dict[str, Any] = field(default_factory=dict)
    ppo: dict[str, Any] = field(default_factory=dict)
    files: dict[str, str] = field(default_factory=dict)
    covers: tuple[str, ...] | None = None

    def sweep_file(self, figure: Figure) -> Path:
        """The sweep file of ``figure`` under this profile: ``files``' entry (a file of
        ``configs/experiments/``), else the figure's own. A one-line ValueError for a figure
        the profile does not cover."""
        if self.covers is not None and figure.name not in self.covers:
            raise ValueError(f"profile {self.name!r} covers only {', '.join(self.covers)} "
                             f"(docs/experiments.md), not {figure.name}")
        name = self.files.get(figure.name)
        return figure.file if name is None else figure.file.with_name(name)


PROFILES = {p.name: p for p in (
    Profile("smoke", "every figure's pipeline end to end, tiny (minutes; numbers meaningless)",
            seeds=(0,), episodes_2d=3, episodes_3d=1, curve_points=2, x_points=2,
            task={"max_steps": 60},
            train=SMOKE_TRAIN, ppo={"timesteps": 48, "n_steps": 16, "batch_size": 16, "envs": 1}),
    Profile("quick", "4 % of the paper's training budget: 400 episodes per run (300, 2 %, for "
            "n > 6), PPO 120,000 timesteps, 500 2D and 20 MuJoCo evaluation episodes per point",
            episodes=400, episodes_large=300, episodes_3d=20, ppo_timesteps=120_000,
            curve_points=10),
    Profile("paper", "the paper's budget and stated settings for the DAO cells of Figs. 10 to 12 "
            "only (3v3 at relative speed 1.0, POLICY3 and POLICY1, MATD3 and DAO-MATD3): "
            "10,000 training episodes per run, batch 1024, learning rate 1e-3, 500 2D and 100 "
            "MuJoCo evaluation episodes per point",
            files={"fig10": PAPER_FILE, "fig11": PAPER_FILE, "fig12": PAPER_FILE},
            covers=("fig10", "fig11", "fig12")),
)}


def _grid_subset(raw: dict[str, Any], x_field: str, points: int) -> None:
    """Keep ``points`` x values (the first and the last for 2) of the grid key setting x."""
    for key, values in raw.get("grid", {}).items():
        if x_field in grid_fields(key) and len(values) > points:
            step = (len(values) - 1) / (points - 1)
            raw["grid"][key] = [values[round(k * step)] for k in range(points)]


def _overrides(profile: Profile, episodes: int | None, eval_every: int | None) -> list[str]:
    def toml(value: Any) -> str:
        return repr(value).lower() if isinstance(value, bool) else repr(value).replace("'", '"')

    out = [f"task.{k}={toml(v)}" for k, v in profile.task.items()]
    out += [f"train.{k}={toml(v)}" for k, v in profile.train.items()]
    out += [f"ppo.{k}={toml(v)}" for k, v in profile.ppo.items()]
    for key, value in (("sweep.episodes_2d", profile.episodes_2d),
                       ("sweep.episodes_3d", profile.episodes_3d),
                       ("ppo.timesteps", profile.ppo_timesteps), ("train.episodes", episodes),
                       ("train.eval_every", eval_every)):
        if value is not None:
            out.append(f"{key}={value}")
    return out


# the figures' own axes and scenario: a geometry preset does not set them
SCENARIO_FIELDS = ("n_pursuers", "n_evaders", "relative_speed", "allocation", "evader_path")


@dataclass(frozen=True)
class Geometry:
    """A task preset applied to every cell of every figure (``--geometry NAME``): its fields
    except :data:`SCENARIO_FIELDS` and the team-size fields it leaves at their resolved
    default (those follow each cell's team: Fig. 8 keeps its n > 6 values), over the figure
    file's ``[task]`` and under the series' and the grid's fields."""

    name: str
    task: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "task": self.task}


def geometry(name: str) -> Geometry:
    """The geometry of task preset ``name`` (``configs/NAME.toml``, or a task TOML's path). A
    one-line ValueError (``TaskError``) for an unknown preset or a bad field."""
    from mamtp_mj.task import _check_task_file, read_toml, task_from_dict

    raw = read_toml(name)
    _check_task_file(raw, name)
    data = dict(raw["task"]) if "task" in raw else dict(raw)
    chosen = task_from_dict(data, source=name).to_dict(explicit_only=True)  # every field checked
    fields = {k: v for k, v in data.items() if k not in SCENARIO_FIELDS and k in chosen}
    return Geometry(Path(name).stem, fields)


def figure_sweep(figure: Figure, profile: Profile, seeds: Sequence[int] | None = None,
                 geometry: Geometry | None = None) -> Sweep:
    """The figure's sweep under ``profile`` (``seeds``: None, the profile's; ``geometry``: a
    task preset over every cell, None: the files' own). One-line
    :class:`~mamtp.sweep.spec.SweepError` for a bad file or value."""
    file = profile.sweep_file(figure)
    raw = tomllib.loads(file.read_text())
    if geometry is not None:
        raw["task"] = {**raw.get("task", {}), **geometry.task}
    if profile.x_points is not None and not figure.curves:
        _grid_subset(raw, figure.x_field, profile.x_points)
    seeds = list(profile.seeds if seeds is None else seeds)
    sweep = build_sweep(raw, seeds, _overrides(profile, None, None))
    large = {c.task.n_pursuers > LARGE_TEAM for c in sweep.cells}
    if len(large) > 1:
        raise ValueError(f"{file}: mixes teams of n <= {LARGE_TEAM} and n > {LARGE_TEAM}, "
                         "whose training budgets differ; split it")
    episodes = profile.episodes_large if large == {True} else profile.episodes
    eval_every = None
    if figure.curves and profile.curve_points is not None:
        total = episodes or sweep.cells[0].train.episodes
        eval_every = max(1, total // profile.curve_points)
    if episodes is None and eval_every is None:
        return sweep
    return build_sweep(raw, seeds, _overrides(profile, episodes, eval_every))
