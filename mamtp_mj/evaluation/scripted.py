"""Scripted pursuers: the baselines every learned policy is compared with.

- Pure pursuit: turn toward the assigned target at up to the maximum rate.
- Proportional navigation (PN): turn by N times the line-of-sight rate plus a small share of
  pure pursuit; it needs the observation's rate entries (``TaskConfig.observe_rates``).
- Encircle (beyond the paper, for evaders faster than the pursuers, docs/fast_evaders.md): the
  pursuers on one target spread onto slots of a fan around it and close it, and the one ahead
  of the target's motion cuts it off; it needs the rate entries too.

All read only the observation (alpha_iT, the signed angle from the heading to the target, is
entry 7; the LOS rate the first rate entry), so they run unchanged on the 2D and the 3D model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple

import numpy as np

from mamtp_mj.rules.motion import norm2, wrap_angle
from mamtp_mj.task import Obs, TaskConfig

Policy = Callable[[np.ndarray], np.ndarray]

# The PN gains, defined here only: the defaults of training's pn_prior (TrainConfig.pn_gain,
# TrainConfig.pn_pursuit_gain) are these constants.
PN_GAIN = 5.0  # N: turn per step = N x the LOS change per step (docs/observation.md study)
PN_PURSUIT_GAIN = 0.2  # share of pure pursuit (alpha_iT / w_max)


def pure_pursuit_policy(task: TaskConfig) -> Policy:
    """A deterministic policy ``obs [B, n, obs_dim] -> actions [B, n]`` in [-1, 1]."""
    w_max = task.max_turn_per_step

    def policy(obs: np.ndarray) -> np.ndarray:
        alpha = np.asarray(obs)[..., Obs.BEARING].astype(np.float64) * np.pi
        return np.clip(alpha / w_max, -1.0, 1.0)

    return policy


def proportional_navigation_policy(
    task: TaskConfig, gain: float = PN_GAIN, pursuit_gain: float = PN_PURSUIT_GAIN
) -> Policy:
    """PN: ``clip(pursuit_gain * alpha_iT / w_max + gain * LOS rate / w_max, -1, 1)``.

    The task must have ``observe_rates`` (the LOS rate over w_max is observation entry
    ``obs_dim - 2``); a ValueError says so otherwise."""
    _need_rates(task, "proportional-navigation")
    w_max = task.max_turn_per_step
    los_index = task.los_rate_index

    def policy(obs: np.ndarray) -> np.ndarray:
        o = _checked(obs, task)
        turn = pursuit_gain * o[..., Obs.BEARING] * np.pi / w_max + gain * o[..., los_index]
        return np.clip(turn, -1.0, 1.0)

    return policy


def _need_rates(task: TaskConfig, what: str) -> None:
    if not task.observe_rates:
        raise ValueError(f"the {what} pursuer needs the task's observe_rates = true "
                         "(the line-of-sight rate); e.g. --set observe_rates=true")


def _checked(obs: np.ndarray, task: TaskConfig) -> np.ndarray:
    """The observations as float64, refused (ValueError) when their last axis is not obs_dim."""
    o = np.asarray(obs).astype(np.float64)
    if o.shape[-1] != task.obs_dim:
        raise ValueError(f"observations of shape {o.shape}; expected [..., {task.obs_dim}] "
                         "(the task's observation with its rate entries)")
    return o


# ---------------------------------------------------------------- encircle


@dataclass(frozen=True)
class EncircleGains:
    """Gains of :func:`encircle_policy`. Lengths over R; "time-to-go" is d_iT over the
    pursuer's step length, in policy steps. Tuned on seeds 100 to 102 (docs/fast_evaders.md)."""

    engage: float = 0.8  # teammates within this distance (over R) of my target share it
    arc: float = 0.75  # angle between slots, as a fraction of the even spacing 2 pi / k
    radius_gain: float = 0.36  # goal on my slot's ray at this fraction of d_iT from the target
    lead: float = 0.37  # aim at the target extrapolated this fraction of the time-to-go ahead
    blocker: float = 2.3  # the front pursuer intercepts, at most this x its time-to-go ahead
    #   (0: no front pursuer, every one takes its slot)
    turn_gain: float = 2.0  # action = turn_gain x heading error / w_max, clipped
    invert_apf: bool = True  # turn so that the APF's velocity, not the heading, hits the goal


ENCIRCLE = EncircleGains()


class Seen(NamedTuple):
    """What one observation says, world frame, lengths over R (``[B, n, ...]``)."""

    heading: np.ndarray  # [B, n] rad
    target: np.ndarray  # [B, n, 2] from me to my target
    distance: np.ndarray  # [B, n] d_iT
    mates: np.ndarray  # [B, n, n-1, 2] from me to each other pursuer
    target_step: np.ndarray  # [B, n, 2] my target's displacement over the last step


def _unit(v: np.ndarray) -> np.ndarray:
    norm = norm2(v)[..., None]
    return np.where(norm > 1e-12, v / np.maximum(norm, 1e-12), 0.0)


def _angle(v: np.ndarray) -> np.ndarray:
    return np.arctan2(v[..., 1], v[..., 0])


def _polar(angle: np.ndarray) -> np.ndarray:
    return np.stack([np.cos(angle), np.sin(angle)], axis=-1)


def read_observation(obs: np.ndarray, task: TaskConfig) -> Seen:
    """Decode observations ``[B, n, obs_dim]`` (with rate entries) into world-frame geometry.

    The target's last displacement comes from the rates: the target one step ago was at distance
    ``d_iT - range rate`` and bearing ``LOS angle - LOS rate`` from where I was, and I moved one
    step length along my heading (the APF's share of my motion is left out)."""
    o = _checked(obs, task)
    heading = o[..., Obs.HEADING] * np.pi
    target = o[..., Obs.TARGET_DX:Obs.TARGET_DY + 1]
    distance = norm2(target)
    ends = Obs.TEAMMATES + 2 * (task.n_pursuers - 1)
    mate_bearing = o[..., Obs.TEAMMATES + 1:ends:2] * np.pi + heading[..., None]
    mates = o[..., Obs.TEAMMATES:ends:2, None] * _polar(mate_bearing)
    step = task.pursuer_speed * task.dt / task.arena_radius
    los = o[..., task.los_rate_index] * task.max_turn_per_step
    before = (distance - o[..., task.range_rate_index] * step)[..., None] * _polar(
        _angle(target) - los)
    target_step = target - before + step * _polar(heading)
    return Seen(heading, target, distance, mates, target_step)


def slot_directions(seen: Seen, gains: EncircleGains) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each pursuer's slot around its target: (slot direction from the target [B, n, 2], k
    pursuers sharing it [B, n], whether I am the front one [B, n]).

    The k sharing pursuers (me and the teammates within ``engage`` of my target) take k slots
    spaced ``arc * 2 pi / k`` apart, centred on the direction from the target to their centroid,
    in the order of their angles around the target (so no two cross). The front one is the
    sharing pursuer farthest along the target's motion (none when k = 1 or it is not moving)."""
    to_mates = seen.mates - seen.target[..., None, :]  # from my target to each teammate
    shares = norm2(to_mates) <= gains.engage
    k = 1 + shares.sum(axis=-1)
    centroid = (seen.mates * shares[..., None]).sum(axis=-2) / k[..., None]
    axis = _angle(centroid - seen.target)
    mine = wrap_angle(_angle(-seen.target) - axis)
    theirs = wrap_angle(_angle(to_mates) - axis[..., None])
    rank = (shares & (theirs < mine[..., None])).sum(axis=-1)
    slot = axis + (rank - (k - 1) / 2.0) * (gains.arc * 2.0 * np.pi / k)
    motion = _unit(seen.target_step)
    along_me = -(seen.target * motion).sum(axis=-1)
    along_mates = (to_mates * motion[..., None, :]).sum(axis=-1)
    moving = norm2(seen.target_step) > 1e-9
    front = moving & (k > 1) & ~(shares & (along_mates > along_me[..., None])).any(axis=-1)
    return _polar(slot), k, front


def interception_time(target: np.ndarray, target_step: np.ndarray, step: float) -> np.ndarray:
    """Smallest t >= 0 (policy steps) with |target + t target_step| = t step: where a pursuer
    moving ``step`` per step meets a target moving in a straight line; inf where it cannot."""
    a = (target_step * target_step).sum(axis=-1) - step * step
    b = 2.0 * (target * target_step).sum(axis=-1)
    c = (target * target).sum(axis=-1)
    disc = b * b - 4.0 * a * c
    root = np.sqrt(np.maximum(disc, 0.0))
    safe_a = np.where(np.abs(a) > 1e-12, a, 1e-12)
    roots = np.stack([(-b - root) / (2.0 * safe_a), (-b + root) / (2.0 * safe_a)], axis=-1)
    roots = np.where((roots >= 0) & (disc >= 0)[..., None], roots, np.inf)
    return roots.min(axis=-1)


def encircle_goal(seen: Seen, task: TaskConfig, gains: EncircleGains = ENCIRCLE) -> np.ndarray:
    """Where each pursuer heads, relative to itself, over R ``[B, n, 2]``.

    On my slot's ray from the target led by ``lead`` x the time-to-go along its last step, at
    ``radius_gain * d_iT`` from it; the front pursuer instead heads for the straight-line
    interception point (at most ``blocker`` x the time-to-go ahead)."""
    step = task.pursuer_speed * task.dt / task.arena_radius
    togo = seen.distance / step  # steps to cover d_iT
    slot, _, front = slot_directions(seen, gains)
    front = front & (gains.blocker > 0)
    led = seen.target + seen.target_step * (gains.lead * togo)[..., None]
    goal = led + (gains.radius_gain * seen.distance)[..., None] * slot
    t_meet = np.minimum(interception_time(seen.target, seen.target_step, step), gains.blocker * togo)
    meet = seen.target + seen.target_step * t_meet[..., None]
    return np.where(front[..., None], meet, goal)


def apf_heading(direction: np.ndarray, seen: Seen, task: TaskConfig) -> np.ndarray:
    """The heading [B, n] (rad) whose APF velocity (Eq. 8 to 10) points along ``direction``.

    The velocity is unit(gamma A_q + alpha e_ij + beta e_Ti): with c = alpha e_ij + beta e_Ti
    (from the observed teammates and target), A_q = (lam d - c) / gamma with lam >= 0 chosen so
    that |A_q| = 1 (the nearest reachable direction when none is)."""
    if not task.apf:
        return _angle(direction)
    scale = task.arena_radius
    dist = norm2(seen.mates)
    d_cz, r_i = task.avoid_radius / scale, task.body_diameter / scale
    weight = np.where(dist <= d_cz, (d_cz - dist) / (d_cz - r_i), 0.0) / np.maximum(dist, 1e-12)
    push = -(weight[..., None] * seen.mates).sum(axis=-2)
    c = task.apf_alpha * push + task.apf_beta * _unit(seen.target)
    d = _unit(direction)
    dc = (d * c).sum(axis=-1)
    lam = dc + np.sqrt(np.maximum(dc * dc - (c * c).sum(axis=-1) + task.apf_gamma ** 2, 0.0))
    return _angle(lam[..., None] * d - c)


def encircle_policy(task: TaskConfig, gains: EncircleGains = ENCIRCLE) -> Policy:
    """Encircle: ``obs [B, n, obs_dim] -> actions [B, n]`` in [-1, 1] (docs/fast_evaders.md).

    Each pursuer turns toward :func:`encircle_goal`, through :func:`apf_heading`.
    Decentralized: each reads only its own observation. The task must have ``observe_rates``
    (a ValueError says so otherwise)."""
    _need_rates(task, "encircle")
    w_max = task.max_turn_per_step

    def policy(obs: np.ndarray) -> np.ndarray:
        seen = read_observation(obs, task)
        goal = encircle_goal(seen, task, gains)
        heading = apf_heading(goal, seen, task) if gains.invert_apf else _angle(goal)
        return np.clip(gains.turn_gain * wrap_angle(heading - seen.heading) / w_max, -1.0, 1.0)

    return policy


class Baseline(StrEnum):
    """The scripted policies by name (``mamtp eval --policy``, a sweep's ``baselines``): the one
    list of their names; :data:`SCRIPTED` holds one entry for each."""

    PURSUIT = "pursuit"
    PN = "pn"
    ENCIRCLE = "encircle"  # beyond the paper: for evaders faster than the pursuers


class Scripted(NamedTuple):
    """A scripted policy by name: its maker, whether it reads the rate entries, its name."""

    make: Callable[[TaskConfig], Policy]
    needs_rates: bool
    description: str


SCRIPTED: dict[Baseline, Scripted] = {
    Baseline.PURSUIT: Scripted(pure_pursuit_policy, False, "scripted pure pursuit"),
    Baseline.PN: Scripted(proportional_navigation_policy, True, "scripted proportional navigation"),
    Baseline.ENCIRCLE: Scripted(encircle_policy, True, "scripted encircle"),
}


def scripted_entry(name: str | Baseline) -> Scripted:
    """The entry of :data:`SCRIPTED` named ``name``; an unknown name is a one-line ValueError."""
    try:
        return SCRIPTED[Baseline(name)]
    except (ValueError, KeyError):
        allowed = [b.value for b in Baseline if b in SCRIPTED]
        raise ValueError(f"unknown scripted policy {str(name)!r}; expected one of {allowed}") from None


def scripted_policy(name: str | Baseline, task: TaskConfig) -> tuple[Policy, TaskConfig]:
    """The scripted policy ``name`` (a :class:`Baseline`) and the task it runs on: the given
    one, with ``observe_rates`` turned on where the policy reads the rates."""
    entry = scripted_entry(name)
    if entry.needs_rates and not task.observe_rates:
        task = task.replace(observe_rates=True)
    return entry.make(task), task
