"""A sweep as data: the sweep TOML, validated up front, and the cells it expands to.

```toml
[sweep]                          # how every unit is evaluated
name = "speeds"
seeds = [0, 1, 2]
evaluate = ["2d", "3d"]
episodes_2d = 500
episodes_3d = 100
sensors = "rtk"
baselines = ["pursuit", "pn"]

[task]                           # the base task, as in a training TOML
[train]                          # the base training settings, as in a training TOML

[grid]                           # the cross product of these lists
"task.relative_speed" = [0.8, 1.0, 1.2]
"train.algo" = ["matd3", "dao-matd3"]

[[cells]]                        # explicit cells added to the product (base + these values)
"task.n_pursuers" = 9
```

For the experiments of ``configs/experiments/`` (each a figure of the paper) the format has:

```toml
[sweep]
base = "configs/train/3v3_matd3.toml"   # a training TOML under [task] and [train]
evaluate_best = false                   # evaluate policy.pt only, not policy_best.pt as well
snapshots = ["3d"]                      # also every evaluated policy of the training, here

[ppo]                                   # the PPO learner's settings (mamtp.training.ppo)
timesteps = 120000

[grid]
"task.n_pursuers+task.n_evaders" = [2, 3, 4]   # fields joined by + all take the value

[[series]]                              # a named set of fields, crossed with the grid
name = "mamtp"
base = "configs/train/3v3_dao_matd3_pn.toml"   # its own training TOML (default: the sweep's)
learner = "matd3"                       # or "ppo" (default "matd3": MATD3 / DAO-MATD3)
baselines = ["pursuit", "pn"]           # its own baselines (default: the sweep's)
"train.algo" = "dao-matd3"
```

A cell's tables are, lowest first: its base TOML, the file's ``[task]`` / ``[train]`` /
``[ppo]`` (with ``--set``), its series' fields, its grid (or explicit cell) fields. With
``[[series]]`` the cells are every series times every grid point, ids ``<series>,<grid id>``;
explicit ``[[cells]]`` stay outside the series, on the sweep's base.

Every error is one line naming the key, the value and what is allowed, raised before anything
runs: every cell's task and training table is built (and so checked) here.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from mamtp.training.config import (
    REMOVED_OPTIONS,
    TRAIN_FIELDS,
    TrainConfig,
    TrainConfigError,
    drop_removed_options,
    load_config,
    merge_tables,
    read_tables,
)
from mamtp.training.learners import Learner, LearnerError, learner
from mamtp.training.ppo import PPO_FIELDS, PPO_TABLE, PPOConfig
from mamtp_mj.config import ConfigError, Table
from mamtp_mj.evaluation.scripted import Baseline  # the scripted baselines: one list of names
from mamtp_mj.sim3d.safety import DEFAULT as DEFAULT_SAFETY
from mamtp_mj.sim3d.safety import FILTERS as SAFETY_FILTERS
from mamtp_mj.sim3d.sensors import SensorPreset
from mamtp_mj.task import FIELD_NAMES, TaskConfig, parse_value


class SweepError(ConfigError):
    """A bad sweep file, ``--seeds`` or ``--set`` (one line)."""


class Sim(StrEnum):
    """Where a trained policy is evaluated."""

    TWO_D = "2d"
    THREE_D = "3d"


@dataclass(frozen=True)
class SweepSettings:
    """The ``[sweep]`` table. ``eval_seed``: the evaluation seed of every unit (the training's
    own evaluations, which pick the best policy, use ``train.eval_seed``, another seed).
    ``side_by_side``: the seeds of a cell train together in one process
    (:func:`mamtp.training.side_by_side.train_side_by_side`; the same runs, faster on a CPU).
    ``base``: a training TOML under ``[task]`` and ``[train]`` ("": none). ``evaluate_best``:
    evaluate ``policy_best.pt`` beside ``policy.pt``. ``snapshots``: the sims in which every
    evaluated policy of a training (``snapshots/``) is also evaluated (curves over training).
    ``safety``: the MuJoCo safety filter between pursuers (``off`` or a name of
    :data:`mamtp_mj.sim3d.safety.FILTERS`; docs/safety.md, beyond the paper)."""

    name: str = "sweep"
    seeds: tuple[int, ...] = (0,)
    evaluate: tuple[Sim, ...] = (Sim.TWO_D,)
    episodes_2d: int = 500
    episodes_3d: int = 100
    sensors: SensorPreset = SensorPreset.RTK
    baselines: tuple[Baseline, ...] = ()
    eval_seed: int = 0
    side_by_side: bool = True
    base: str = ""
    evaluate_best: bool = True
    snapshots: tuple[Sim, ...] = ()
    safety: str = DEFAULT_SAFETY

    def __post_init__(self) -> None:
        SWEEP_TABLE.check_types(self)
        SWEEP_TABLE.check(self, "safety", lambda v: v in SAFETY_FILTERS,
                          f"one of {', '.join(SAFETY_FILTERS)}")
        SWEEP_TABLE.check(self, "name", lambda v: bool(v.strip()), "a non-empty string")
        for name in ("seeds", "evaluate"):
            SWEEP_TABLE.check(self, name, lambda v: len(v) > 0, "a non-empty list")
        SWEEP_TABLE.check(self, "seeds", lambda v: all(s >= 0 for s in v) and len(set(v)) == len(v),
                          "distinct non-negative integers")
        SWEEP_TABLE.check(self, ("episodes_2d", "episodes_3d"), lambda v: v >= 1, "an integer >= 1")
        SWEEP_TABLE.check(self, "eval_seed", lambda v: v >= 0, "a non-negative integer")
        for name in ("evaluate", "baselines", "snapshots"):
            SWEEP_TABLE.check(self, name, lambda v: len(set(v)) == len(v), "a list without repeats")


SWEEP_TABLE = Table(SweepSettings, "sweep", SweepError)
TABLES = ("sweep", "task", "train", "ppo", "grid", "series", "cells")
BASE_TABLES = ("task", "train", "ppo")  # the tables a cell's fields go over
PREFIXES = {"task": FIELD_NAMES, "train": TRAIN_FIELDS, "ppo": PPO_FIELDS}
SERIES_KEYS = ("name", "base", "learner", "baselines")  # a [[series]] table's keys besides fields
SERIES_NAME = re.compile(r"[a-z0-9][a-z0-9_-]*")


@dataclass(frozen=True)
class Series:
    """One ``[[series]]`` table: a name, its ``fields`` (crossed with the grid), its own base
    TOML ("": the sweep's), learner, and baselines (None: the sweep's)."""

    name: str
    fields: dict[str, Any]
    base: str = ""
    learner: Learner = Learner.MATD3
    baselines: tuple[Baseline, ...] | None = None


@dataclass(frozen=True)
class Cell:
    """One point of the grid: ``fields`` ("task.X" / "train.Y" / "ppo.Z" -> value) over the
    base tables, and the task, training and PPO settings they resolve to; its series (None
    outside any), learner and baselines (None: the sweep's)."""

    id: str
    fields: dict[str, Any]
    task: TaskConfig
    train: TrainConfig
    series: str | None = None
    learner: Learner = Learner.MATD3
    ppo: PPOConfig = field(default_factory=PPOConfig)
    baselines: tuple[Baseline, ...] | None = None

    def to_dict(self) -> dict[str, Any]:
        """The resolved cell, as ``sweep.toml`` records it."""
        out = {"id": self.id, "fields": self.fields, "series": self.series,
               "learner": self.learner.value, "task": self.task.to_dict(),
               "train": self.train.to_dict(), "ppo": PPO_TABLE.to_dict(self.ppo)}
        if self.baselines is not None:
            out["baselines"] = [b.value for b in self.baselines]
        return out


@dataclass(frozen=True)
class Sweep:
    """A validated sweep: its settings, base tables, grid, explicit cells and resolved cells."""

    settings: SweepSettings
    task: dict[str, Any]
    train: dict[str, Any]
    grid: dict[str, list[Any]]
    explicit: list[dict[str, Any]]
    cells: list[Cell]
    ppo: dict[str, Any] = field(default_factory=dict)
    series: list[Series] = field(default_factory=list)

    def units(self) -> list[tuple[Cell, int]]:
        """Every (cell, seed) pair, cell by cell."""
        return [(c, s) for c in self.cells for s in self.settings.seeds]

    def to_dict(self) -> dict[str, Any]:
        """The resolved sweep (``sweep.toml``): the tables as given (after --seeds / --set) and
        every cell's id, fields and resolved task and training tables."""
        series = [{"name": s.name, "base": s.base, "learner": s.learner.value, **s.fields}
                  | ({} if s.baselines is None else {"baselines": [b.value for b in s.baselines]})
                  for s in self.series]
        return {"sweep": SWEEP_TABLE.to_dict(self.settings), "task": self.task, "train": self.train,
                "ppo": self.ppo, "grid": self.grid, "series": series, "cells": self.explicit,
                "resolved": [c.to_dict() for c in self.cells]}


def _fail(key: str, value: Any, allowed: str) -> SweepError:
    return SweepError(f"sweep key {key}={value!r} is not allowed: {allowed}")


def _check_field_key(key: str, where: str) -> tuple[str, str]:
    prefix, _, name = key.partition(".")
    if prefix not in PREFIXES or not name:
        raise SweepError(f"{where} key {key!r} is not allowed: must be task.FIELD, train.FIELD "
                         "or ppo.FIELD")
    if prefix == "train" and name in REMOVED_OPTIONS:
        commit = REMOVED_OPTIONS[name].commit
        raise SweepError(f"{where} key {key!r}: the option was removed after its trial; commit "
                         f"{commit} is the last to have it (git checkout {commit} reruns it)")
    if name not in PREFIXES[prefix]:
        raise SweepError(f"{where} key {key!r}: unknown {prefix} field {name!r}; allowed: "
                         f"{', '.join(PREFIXES[prefix])}")
    return prefix, name


def _scalar(value: Any) -> bool:
    return isinstance(value, (bool, int, str)) or (isinstance(value, float) and math.isfinite(value))


def grid_fields(key: str) -> list[str]:
    """The fields a grid key sets: ``"task.n_pursuers+task.n_evaders"`` sets both."""
    return key.split("+")


def _check_grid(grid: Any) -> dict[str, list[Any]]:
    if not isinstance(grid, Mapping):
        raise _fail("grid", grid, "a table of task.FIELD / train.FIELD = [values]")
    seen: set[str] = set()
    for key, values in grid.items():
        for name in grid_fields(key):
            _check_field_key(name, "grid")
            if name in seen:
                raise _fail(f"grid.{key}", values, f"{name} is set by another grid key")
            seen.add(name)
        if not isinstance(values, list):
            raise _fail(f"grid.{key}", values, "a list of values")
        if not values:
            raise _fail(f"grid.{key}", values, "a non-empty list")
        bad = [v for v in values if not _scalar(v)]
        if bad:
            raise _fail(f"grid.{key}", bad[0], "a number, string or true/false")
        if len(set(map(repr, values))) != len(values):
            raise _fail(f"grid.{key}", values, "a list without repeats")
    return {k: list(v) for k, v in grid.items()}


def _check_fields(table: Mapping[str, Any], where: str) -> dict[str, Any]:
    for key, value in table.items():
        _check_field_key(key, where)
        if not _scalar(value):
            raise _fail(f"{where}.{key}", value, "a number, string or true/false")
    return dict(table)


def _check_cells(cells: Any) -> list[dict[str, Any]]:
    if not isinstance(cells, list) or not all(isinstance(c, Mapping) for c in cells):
        raise _fail("cells", cells, "an array of tables ([[cells]])")
    for k, cell in enumerate(cells):
        if not cell:
            raise _fail(f"cells[{k}]", {}, "at least one task.FIELD / train.FIELD = value")
    return [_check_fields(c, f"cells[{k}]") for k, c in enumerate(cells)]


def _closed(value: Any, kind: type[StrEnum], key: str) -> None:
    allowed = [m.value for m in kind]
    if not isinstance(value, list) or any(v not in allowed for v in value) \
            or len(set(value)) != len(value):
        raise _fail(key, value, f"a list of {', '.join(allowed)} without repeats")


def _one_series(table: Mapping[str, Any], k: int) -> Series:
    name = table.get("name")
    if not isinstance(name, str) or not SERIES_NAME.fullmatch(name):
        raise _fail(f"series[{k}].name", name, "a name of lower-case letters, digits, - and _")
    learner_name = table.get("learner", Learner.MATD3.value)
    try:
        learner(learner_name)
    except LearnerError:
        raise _fail(f"series.{name}.learner", learner_name,
                    f"one of {', '.join(m.value for m in Learner)}") from None
    base = table.get("base", "")
    if not isinstance(base, str):
        raise _fail(f"series.{name}.base", base, "a training TOML file name")
    baselines = table.get("baselines")
    if baselines is not None:
        _closed(baselines, Baseline, f"series.{name}.baselines")
    fields = _check_fields({k: v for k, v in table.items() if k not in SERIES_KEYS}, f"series.{name}")
    return Series(name, fields, base, Learner(learner_name),
                  None if baselines is None else tuple(Baseline(b) for b in baselines))


def _check_series(series: Any) -> list[Series]:
    if not isinstance(series, list) or not all(isinstance(s, Mapping) for s in series):
        raise _fail("series", series, "an array of tables ([[series]])")
    out = [_one_series(table, k) for k, table in enumerate(series)]
    names = [s.name for s in out]
    if len(set(names)) != len(names):
        raise _fail("series", names, "distinct series names")
    return out


def cell_id(fields: Mapping[str, Any]) -> str:
    """A readable, file-name-safe id: ``relative_speed=0.8,algo=matd3`` (``base`` for none)."""
    if not fields:
        return "base"
    parts = [f"{k.partition('.')[2]}={str(v).lower() if isinstance(v, bool) else v}"
             for k, v in fields.items()]
    return ",".join(parts).replace("/", "_").replace(" ", "_")


def read_base(name: str) -> dict[str, dict[str, Any]]:
    """The ``[task]`` and ``[train]`` tables of the training TOML ``name`` (empty for ""): a
    path, else one in the installed configs (``configs/train/<name>.toml`` resolves there too)."""
    if not name:
        return {"task": {}, "train": {}}
    path = Path(name)
    if not path.is_file():
        parts = path.parts[1:] if path.parts[:1] == ("configs",) else path.parts
        installed = Path(str(resources.files("mamtp.configs"))).joinpath(*parts)
        path = installed if installed.is_file() else path
    if not path.is_file():
        raise SweepError(f"sweep base {name!r} does not exist: give a training TOML, e.g. "
                         "configs/train/3v3_matd3.toml")
    try:
        return read_tables(path)  # over its own base, as training reads it
    except TrainConfigError as exc:
        raise SweepError(f"sweep base {name!r}: {exc}") from None


def _resolve(cid: str, fields: dict[str, Any], tables: Mapping[str, dict[str, Any]],
             series: Series | None = None) -> Cell:
    """The cell ``cid``: ``fields`` over ``tables`` (its base TOML under the file's tables)."""
    merged = {name: dict(tables[name]) for name in BASE_TABLES}
    for key, value in fields.items():
        prefix, name = key.split(".", 1)
        merged[prefix][name] = value
    try:
        task, train = load_config({"task": merged["task"], "train": merged["train"]})
        ppo = PPO_TABLE.from_dict(merged["ppo"], source="ppo")
    except ConfigError as exc:
        raise SweepError(f"cell {cid}: {exc}") from None
    if series is None:
        return Cell(cid, fields, task, train, ppo=ppo)
    return Cell(cid, fields, task, train, series.name, series.learner, ppo, series.baselines)


def _check_base(tables: Mapping[str, dict[str, Any]]) -> None:
    """Unknown keys of the base tables, and the closed sets of ``[sweep]``, named clearly."""
    for prefix, names in PREFIXES.items():
        for key in tables[prefix]:
            if key not in names:
                raise SweepError(f"[{prefix}] key {key!r}: unknown {prefix} field; allowed: "
                                 f"{', '.join(names)}")
    closed = {"evaluate": Sim, "baselines": Baseline, "snapshots": Sim}
    for key, kind in closed.items():
        values = tables["sweep"].get(key, [])
        allowed = [m.value for m in kind]
        if not isinstance(values, list) or any(v not in allowed for v in values):
            raise _fail(f"sweep.{key}", values, f"a list of {', '.join(allowed)}")
    sensors = tables["sweep"].get("sensors", SensorPreset.RTK.value)
    if sensors not in [m.value for m in SensorPreset]:
        raise _fail("sweep.sensors", sensors, f"one of {', '.join(m.value for m in SensorPreset)}")


def _apply_overrides(tables: dict[str, dict[str, Any]], overrides: Iterable[str],
                     fixed: Mapping[str, str]) -> None:
    """``--set`` items into ``tables``; ``fixed``: field -> what sets it in every cell."""
    for item in overrides:
        key, eq, text = item.partition("=")
        key = key.strip()
        prefix, _, name = key.partition(".")
        if not eq or prefix not in ("sweep", *BASE_TABLES) or not name:
            raise SweepError(f"--set {item!r} is not allowed: must be sweep.KEY=VALUE, "
                             "task.FIELD=VALUE, train.FIELD=VALUE or ppo.FIELD=VALUE")
        if key in fixed:
            raise SweepError(f"--set {item!r} is not allowed: {fixed[key]} sets {key} "
                             "(change the sweep file instead)")
        tables[prefix][name] = parse_value(text.strip())


def _series_cells(series: list[Series], combos: list[dict[str, Any]],
                  tables: Mapping[str, dict[str, Any]], settings: SweepSettings) -> list[Cell]:
    """Every series times every grid point (the grid alone without series)."""
    if not series:
        return [_resolve(cell_id(f), f, tables) for f in combos]
    bases = {b: read_base(b) for b in {s.base or settings.base for s in series}}
    cells = []
    for s in series:
        base = bases[s.base or settings.base]
        merged = merge_tables(base, tables, BASE_TABLES)
        for f in combos:
            cid = s.name if not f else f"{s.name},{cell_id(f)}"
            cells.append(_resolve(cid, {**s.fields, **f}, merged, s))
    return cells


def build_sweep(raw: Mapping[str, Any], seeds: Sequence[int] | None = None,
                overrides: Iterable[str] = ()) -> Sweep:
    """Validate a parsed sweep file (with ``--seeds`` and ``--set`` applied) and resolve its
    cells. One-line :class:`SweepError` for anything wrong."""
    unknown = [k for k in raw if k not in TABLES]
    if unknown:
        raise SweepError(f"sweep file: unknown table {unknown[0]!r}; allowed: {', '.join(TABLES)}")
    for name in ("sweep", *BASE_TABLES):
        if not isinstance(raw.get(name, {}), Mapping):
            raise _fail(name, raw[name], "a table")
    tables = {name: dict(raw.get(name, {})) for name in ("sweep", *BASE_TABLES)}
    grid = _check_grid(raw.get("grid", {}))
    series = _check_series(raw.get("series", []))
    fixed = {f: "the grid" for key in grid for f in grid_fields(key)}
    fixed |= {f: f"the series {s.name}" for s in series for f in s.fields}
    _apply_overrides(tables, overrides, fixed)
    if seeds is not None:
        tables["sweep"]["seeds"] = list(seeds)
    _check_base(tables)
    settings = SWEEP_TABLE.from_dict(tables["sweep"], source="sweep")
    explicit = _check_cells(raw.get("cells", []))
    combos = [{f: v for key, v in zip(grid, values, strict=True) for f in grid_fields(key)}
              for values in itertools.product(*grid.values())]
    base = read_base(settings.base)
    sweep_base = merge_tables(base, tables, BASE_TABLES)
    cells = _series_cells(series, combos, tables, settings)
    cells += [_resolve(cell_id(f), f, sweep_base) for f in explicit]
    _check_cells_apart(cells, settings)
    return Sweep(settings, tables["task"], tables["train"], grid, explicit, cells, tables["ppo"],
                 series)


def _check_cells_apart(cells: list[Cell], settings: SweepSettings) -> None:
    """Distinct cell ids, and no training evaluated on the sweep's own evaluation episodes."""
    seen: set[str] = set()
    for cell in cells:
        if cell.id in seen:
            raise SweepError(f"cell {cell.id} appears twice (an explicit cell repeats a grid cell?)")
        seen.add(cell.id)
        picks_best = "best" in learner(cell.learner).policies  # on train.eval_seed
        if picks_best and cell.train.eval_seed == settings.eval_seed:
            raise _fail("sweep.eval_seed", settings.eval_seed,
                        "must differ from train.eval_seed (the seed that picks the best policy)")


def load_sweep(path: str | Path, seeds: Sequence[int] | None = None,
               overrides: Iterable[str] = ()) -> Sweep:
    """Read and validate a sweep TOML file (see :func:`build_sweep`)."""
    path = Path(path)
    if not path.is_file():
        raise SweepError(f"sweep file {str(path)!r} does not exist")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"sweep file {str(path)!r} is not valid TOML: {exc}") from None
    if not isinstance(raw.get("sweep"), dict):
        raise SweepError(f"sweep file {str(path)!r} has no [sweep] table (a training config? "
                         "run it with mamtp train; a sweep file names itself in [sweep])")
    return build_sweep(raw, seeds, overrides)


def parse_seeds(text: str) -> list[int]:
    """``--seeds 0,1,2`` -> [0, 1, 2]; one-line error for anything but non-negative integers."""
    try:
        seeds = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise SweepError(f"--seeds {text!r} is not allowed: comma-separated non-negative integers") \
            from None
    if not seeds or any(s < 0 for s in seeds):
        raise SweepError(f"--seeds {text!r} is not allowed: comma-separated non-negative integers")
    return seeds


def changed_cells(old: Mapping[str, Any], new: Sweep) -> list[str]:
    """What of an existing sweep folder's resolved sweep (``sweep.toml``) the new one changes:
    the evaluation settings (seeds and added cells aside) and each cell present in both."""
    changes = []
    default = SWEEP_TABLE.to_dict(SweepSettings())
    old_settings = {**default, **old.get("sweep", {})}  # keys added since it was written
    if "safety" not in old.get("sweep", {}):  # written before the safety layer: flown without it
        old_settings["safety"] = "off"
    new_settings = SWEEP_TABLE.to_dict(new.settings)
    for key in ("evaluate", "episodes_2d", "episodes_3d", "sensors", "safety", "baselines", "eval_seed",
                "evaluate_best", "snapshots"):
        if old_settings.get(key) != new_settings[key]:
            changes.append(f"sweep.{key}: {old_settings.get(key)!r} -> {new_settings[key]!r}")
    by_id = {c["id"]: c for c in old.get("resolved", [])}
    for cell in new.cells:
        if cell.id in by_id:
            changes += _cell_changes(by_id[cell.id], cell)
    return changes


def _cell_changes(before: Mapping[str, Any], cell: Cell) -> list[str]:
    now = cell.to_dict()
    changes = [f"cell {cell.id}: {key}: {before.get(key, default)!r} -> {now.get(key, default)!r}"
               for key, default in (("learner", Learner.MATD3.value), ("baselines", None))
               if before.get(key, default) != now.get(key, default)]
    for table in ("task", learner(cell.learner).table):
        # a field added since the sweep was written counts as its default; one removed since
        # (mamtp.training.config.REMOVED_OPTIONS) is dropped at its off value, refused at another
        recorded = dict(before.get(table, {}))
        if table == "train":
            recorded = drop_removed_options(recorded, source=f"cell {cell.id}")
        old_t, new_t = {**_table_defaults(table), **recorded}, now[table]
        changes += [f"cell {cell.id}: {table}.{key}: {old_t.get(key)!r} -> {new_t.get(key)!r}"
                    for key in sorted(set(old_t) | set(new_t)) if old_t.get(key) != new_t.get(key)]
    return changes


def _table_defaults(table: str) -> dict[str, Any]:
    """The plain (``sweep.toml``) defaults of the ``task``, ``train`` or ``ppo`` table."""
    if table == "task":
        return TaskConfig().to_dict()
    return TrainConfig().to_dict() if table == "train" else PPO_TABLE.to_dict(PPOConfig())
