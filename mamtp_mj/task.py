"""The task: one frozen, validated config object (docs/design.md §2 to §6), TOML presets, overrides.

Every length is in metres, every time in seconds, every angle in radians (SI units).
Observations and rewards divide lengths by the arena radius (the paper's scale, docs/design.md §2).

Fields whose default depends on the team size (``max_steps``, ``avoid_radius``, ``apf_gamma``,
``replay`` in training) are ``None`` in a TOML file or left out, and resolved to the paper's
value for ``n_pursuers`` at construction (Section 5.1: n > 6 changes them; with the allocation
``policy3-no``, the paper's POLICY3-no, ``avoid_radius`` and ``apf_gamma`` keep their n <= 6
values).
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from importlib import resources
from pathlib import Path
from typing import Any

from mamtp_mj.config import ConfigError, Table


class TaskError(ConfigError):
    """A bad task value; its message is one line naming the field, the value and what is allowed."""


class EvaderPath(StrEnum):
    """The three evader policies of Section 3.1."""

    CIRCLE = "circle"
    CONCENTRIC = "concentric"
    REPULSIVE = "repulsive"


class Allocation(StrEnum):
    """Target allocation strategies of Section 4.4.1 (docs/design.md §5). ``policy3-no`` is
    the sampled POLICY3 of a task that keeps the n <= 6 collision parameters when n > 6 (the
    paper's POLICY3-no): the same allocation as ``policy3-sample``, other task defaults."""

    POLICY1 = "policy1"
    POLICY2 = "policy2"
    POLICY3 = "policy3"
    POLICY3_SAMPLE = "policy3-sample"
    FOCUS = "focus"  # beyond the paper: every pursuer on one target (docs/allocation.md)
    POLICY3_NO = "policy3-no"

    @property
    def sampled(self) -> bool:
        """Whether the strategy draws random maps (it needs ``samples`` and an ``rng``)."""
        return self in (Allocation.POLICY3_SAMPLE, Allocation.POLICY3_NO)


LARGE_TEAM = 6  # n above this uses the Section 5.1 large-team parameters
RATE_ENTRIES = 2  # observe_rates: line-of-sight rate, range rate (appended last)


class Obs(IntEnum):
    """Entries of one pursuer's observation, by index (``obs[..., Obs.BEARING]``).

    The teammate entries follow from ``TEAMMATES`` on, a (distance, bearing) pair for every
    other pursuer in index order; with ``observe_rates`` the two rate entries come last
    (:meth:`TaskConfig.los_rate_index`, :meth:`TaskConfig.range_rate_index`).
    """

    TARGET = 0  # (k + 1) / m: which evader is the assigned target
    HEADING = 1  # psi / pi
    TURN = 2  # omega / w_max: the last clipped action
    TARGET_DISTANCE = 3  # d_iT / R
    TARGET_DX = 4  # d_iT vector / R, world frame (x, then y)
    TARGET_DY = 5
    ABS_BEARING = 6  # |alpha_iT| / pi
    BEARING = 7  # alpha_iT / pi: the target's bearing from the heading, signed
    TEAMMATES = 8  # first teammate distance; its bearing follows


@dataclass(frozen=True)
class TaskConfig:
    """Every parameter of the pursuit task, SI units, the paper's defaults (3v3 repulsive, POLICY3).

    Lengths in metres, speeds in m/s, angles in rad, rates in rad/s, dt in s.
    """

    n_pursuers: int = 3
    n_evaders: int = 3
    relative_speed: float = 1.0  # evader speed / pursuer speed (paper: 0.8 to 1.2)
    evader_path: EvaderPath = EvaderPath.REPULSIVE  # a plain string in TOML and to_dict
    allocation: Allocation = Allocation.POLICY3
    reassign_every: int = 10  # K: policy steps between reassignments (docs/design.md §5)
    max_steps: int | None = None  # timeout: 500 when n <= 6, 1000 when n > 6
    dt: float = 0.1  # s per policy step (policy at 10 Hz)
    apf: bool = True  # artificial potential field of Eq. 8 and 10
    arena_radius: float = 5.0  # m, R (Section 5.2)
    altitude: float = 1.5  # m, the fixed flight altitude of every agent
    pursuer_speed: float = 1.16  # m/s: 0.116 m per 0.1 s step (docs/design.md §2)
    max_turn_rate: float = math.pi  # rad/s: pi/10 rad per 0.1 s step
    capture_radius: float = 0.35  # m, D_cap = 0.07 R
    body_diameter: float = 0.20  # m; the pursuer-pursuer collision distance R_i (0.04 R)
    avoid_radius: float | None = None  # m, D_cz: 0.70 (0.14 R), 0.50 (0.10 R) when n > 6*
    apf_alpha: float = 1.0  # weight of the pursuer-pursuer repulsion e_ij (Eq. 8)
    apf_beta: float = 0.3  # weight of the attraction toward the target e_Ti (Eq. 8)
    apf_gamma: float | None = None  # weight of the policy's heading (Eq. 10): 1/2, 1/10 n > 6*
    #   (*: not with the allocation policy3-no)
    pursuer_start_radius: float = 1.75  # m, pursuers start uniformly in this disc (0.35 R)
    evader_start_radius: float = 4.0  # m, evaders start between this and the border (0.8 R)
    circle_radius: float = 0.9  # single-circle path radius, fraction of R
    concentric_inner: float = 0.5  # concentric paths from this fraction of R ...
    concentric_outer: float = 0.9  # ... to this one, evenly spaced
    evader_turn_sign: int = 1  # +1 counter-clockwise, -1 clockwise (circle paths)
    eta_min: float = 0.5  # repulsive path: border weight eta_e drawn per evader in ...
    eta_max: float = 1.5  # ... [eta_min, eta_max] at reset (Eq. 4)
    r_captor: float = 300.0  # Eq. 5
    r_helper: float = 30.0  # Eq. 5
    r_collide: float = -0.1  # Eq. 7
    policy3_samples: int = 500  # random assignments of the "policy3-sample" strategy
    observe_rates: bool = False  # beyond the paper: 2 more observation entries, the target's
    #   line-of-sight rate and range rate over the last step (docs/design.md §6, docs/observation.md)

    def __post_init__(self) -> None:
        TASK_TABLE.check_types(self)  # the team-size fields may still be None here
        large = self.n_pursuers > LARGE_TEAM
        large_collision = large and self.allocation is not Allocation.POLICY3_NO  # n > 6 set
        defaults = {
            "max_steps": 1000 if large else 500,
            "avoid_radius": round((0.10 if large_collision else 0.14) * self.arena_radius, 12),
            "apf_gamma": 0.1 if large_collision else 0.5,
        }
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        _validate(self)

    # ---- derived quantities (not fields: never typed twice) ----
    @property
    def evader_speed(self) -> float:
        """Evader speed in m/s."""
        return self.relative_speed * self.pursuer_speed

    @property
    def max_turn_per_step(self) -> float:
        """w_max: the largest heading change in one policy step, rad."""
        return self.max_turn_rate * self.dt

    @property
    def body_radius(self) -> float:
        """Radius of one agent's body, m."""
        return self.body_diameter / 2.0

    @property
    def obs_dim(self) -> int:
        """Length of one pursuer's observation: 8 + 2 (n - 1) (docs/design.md §6), plus 2 with
        ``observe_rates``."""
        return Obs.TEAMMATES + 2 * (self.n_pursuers - 1) + (RATE_ENTRIES if self.observe_rates else 0)

    @property
    def los_rate_index(self) -> int:
        """Index of the line-of-sight rate entry (``observe_rates`` only)."""
        if not self.observe_rates:
            raise TaskError("the observation has no rate entries: observe_rates is off")
        return self.obs_dim - RATE_ENTRIES

    @property
    def range_rate_index(self) -> int:
        """Index of the range rate entry (``observe_rates`` only)."""
        return self.los_rate_index + 1

    @property
    def scene_diameter(self) -> float:
        """R_scene of Eq. 6 in normalized lengths: the arena diameter over R, 2."""
        return 2.0

    def replace(self, **changes: Any) -> TaskConfig:
        """A copy with some fields changed, re-validated (team-size defaults re-resolved
        when the team size changes and the field was not given)."""
        return task_from_dict({**self.to_dict(explicit_only=True), **changes})

    def to_dict(self, explicit_only: bool = False) -> dict[str, Any]:
        """Plain dict of every field (enums as their strings); with ``explicit_only``,
        team-size-dependent fields that equal their resolved default are left out so that a
        changed team size re-resolves them."""
        out = TASK_TABLE.to_dict(self)
        if explicit_only:
            default = TaskConfig(n_pursuers=self.n_pursuers, arena_radius=self.arena_radius,
                                 allocation=self.allocation)
            for name in ("max_steps", "avoid_radius", "apf_gamma"):
                if out[name] == getattr(default, name):
                    out.pop(name)
        return out


TASK_TABLE = Table(TaskConfig, "task", TaskError)
FIELD_NAMES = TASK_TABLE.field_names
_fail = TASK_TABLE.fail


def _validate(t: TaskConfig) -> None:
    """The value checks of a task whose field types are checked (``Table.check_types``)."""
    check = TASK_TABLE.check
    check(t, ("n_pursuers", "n_evaders"), lambda v: v >= 1, "must be at least 1")
    check(t, "relative_speed", lambda v: 0.0 < v <= 3.0, "must be in (0, 3]")
    positive = (
        "dt", "arena_radius", "pursuer_speed", "max_turn_rate", "capture_radius",
        "body_diameter", "avoid_radius", "altitude", "pursuer_start_radius",
    )
    check(t, positive, lambda v: v > 0, "must be positive")
    check(t, ("reassign_every", "max_steps", "policy3_samples"), lambda v: v >= 1, "must be at least 1")
    if t.capture_radius >= t.arena_radius:
        _fail("capture_radius", t.capture_radius, f"must be smaller than arena_radius={t.arena_radius}")
    if t.body_diameter >= t.arena_radius:
        _fail("body_diameter", t.body_diameter, f"must be smaller than arena_radius={t.arena_radius}")
    if t.avoid_radius <= t.body_diameter:
        _fail("avoid_radius", t.avoid_radius, f"must exceed body_diameter={t.body_diameter}")
    if t.pursuer_start_radius > t.arena_radius - t.body_radius:
        _fail("pursuer_start_radius", t.pursuer_start_radius,
              f"must be at most arena_radius - body radius = {t.arena_radius - t.body_radius}")
    if not 0 <= t.evader_start_radius < t.arena_radius - t.body_radius:
        _fail("evader_start_radius", t.evader_start_radius,
              f"must be in [0, {t.arena_radius - t.body_radius})")
    check(t, ("circle_radius", "concentric_inner", "concentric_outer"), lambda v: 0 < v < 1,
          "must be a fraction of the arena radius in (0, 1)")
    if t.concentric_inner > t.concentric_outer:
        _fail("concentric_inner", t.concentric_inner,
              f"must not exceed concentric_outer={t.concentric_outer}")
    check(t, "evader_turn_sign", lambda v: v in (-1, 1), "must be 1 or -1")
    if t.eta_min < 0 or t.eta_max < t.eta_min:
        _fail("eta_max", t.eta_max, f"need 0 <= eta_min ({t.eta_min}) <= eta_max")
    if t.apf_alpha < 0 or t.apf_beta < 0 or t.apf_gamma <= 0:
        _fail("apf_gamma", (t.apf_alpha, t.apf_beta, t.apf_gamma),
              "need apf_alpha >= 0, apf_beta >= 0, apf_gamma > 0")


def task_from_dict(data: Mapping[str, Any], source: str = "task") -> TaskConfig:
    """Build a task from a mapping (strings for the enum fields, ints accepted for floats),
    refusing unknown keys with a one-line error."""
    return TASK_TABLE.from_dict(data, source)


def parse_value(text: str) -> Any:
    """Parse the VALUE of ``--set FIELD=VALUE`` as a TOML value, falling back to a bare string."""
    lowered = text.strip()
    if lowered.lower() in ("on", "yes"):
        return True
    if lowered.lower() in ("off", "no"):
        return False
    if lowered.lower() in ("nan", "inf", "-inf", "+inf"):
        return float(lowered)
    try:
        return tomllib.loads(f"v = {lowered}")["v"]
    except tomllib.TOMLDecodeError:
        return lowered


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``["relative_speed=0.9", "evader_path=circle"]`` -> dict, with one-line errors."""
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise TaskError(f"--set {item!r} is not FIELD=VALUE (for example --set relative_speed=0.9)")
        key, value = item.split("=", 1)
        key = key.strip()
        if key not in FIELD_NAMES:
            raise TASK_TABLE.unknown_key_error(key, "--set")
        out[key] = parse_value(value)
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file (a task file, or a training config with a ``[task]`` table)."""
    p = Path(path)
    if not p.is_file():
        preset = preset_path(str(path))
        if preset is None:
            raise TaskError(f"task file {str(path)!r} does not exist (and is not a preset name; "
                            f"presets: {', '.join(list_presets()[:6])}, ...)")
        p = preset
    try:
        return tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise TaskError(f"{p}: not valid TOML: {exc}") from None


def _check_task_file(raw: dict[str, Any], path: str | Path) -> None:
    """Refuse a TOML that is not a task file: keys beside a ``[task]`` table, or tables (a
    training file's ``[train]``, a sweep's ``[sweep]``) among top-level task keys."""
    other = [k for k in raw if k != "task"] if "task" in raw else [
        k for k, v in raw.items() if isinstance(v, dict)]
    if other:
        raise TaskError(f"{str(path)!r} is not a task file: it has {', '.join(map(repr, other))} "
                        "beside the task's keys (give a task TOML or a preset name)")


def load_task(path: str | Path | None = None, overrides: Iterable[str] = ()) -> TaskConfig:
    """The task of a TOML file (or the default task when ``path`` is None) with ``--set`` overrides.

    A file holds the task's keys at top level or in a ``[task]`` table, and nothing else: a
    training or sweep file (other tables beside ``[task]``) is refused in one line.
    """
    data: dict[str, Any] = {}
    source = "default task"
    if path is not None:
        raw = read_toml(path)
        _check_task_file(raw, path)
        data = dict(raw["task"]) if "task" in raw else raw
        source = str(path)
    data.update(parse_overrides(overrides))
    return task_from_dict(data, source=source)


def task_to_toml(task: TaskConfig) -> str:
    """The task as a TOML document (every field, resolved)."""
    import tomli_w

    return tomli_w.dumps(task.to_dict())


def list_presets() -> list[str]:
    """Names of the shipped TOML presets (``configs/NAME.toml``)."""
    root = resources.files("mamtp.configs")
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml"))


def preset_path(name: str) -> Path | None:
    """Path of a shipped preset given its name (``3v3_repulsive_v1.0_policy3``), or None."""
    stem = name[:-5] if name.endswith(".toml") else name
    candidate = resources.files("mamtp.configs") / f"{Path(stem).name}.toml"
    return Path(str(candidate)) if candidate.is_file() else None
