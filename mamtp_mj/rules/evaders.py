"""The three evader policies of Section 3.1 (docs/design.md §3.4), batched over environments.

Positions ``[..., m, 2]`` in metres; the repulsive field of Eq. 4 is evaluated on lengths
normalized by the arena radius, so ``eta`` keeps the paper's meaning. Each path is one entry of
:data:`EVADER_PATHS` (its start and its step), one for every :class:`~mamtp_mj.task.EvaderPath`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from mamtp_mj.rules.motion import dot2, norm2
from mamtp_mj.task import EvaderPath, TaskConfig

_EPS = 1e-12


def _circle_fractions(task: TaskConfig) -> np.ndarray:
    return np.full(task.n_evaders, task.circle_radius)


def _concentric_fractions(task: TaskConfig) -> np.ndarray:
    m = task.n_evaders
    if m == 1:
        return np.array([task.concentric_outer])
    return np.linspace(task.concentric_inner, task.concentric_outer, m)


def _annulus_radius(task: TaskConfig, rng: np.random.Generator) -> np.ndarray:
    """Uniform by area between ``evader_start_radius`` and the border less a body radius (m)."""
    r_in, r_out = task.evader_start_radius, task.arena_radius - task.body_radius
    return np.sqrt(rng.uniform(r_in**2, r_out**2, size=task.n_evaders))


def _circle_radius(task: TaskConfig, rng: np.random.Generator) -> np.ndarray:
    return path_radii(task)  # draws nothing


@dataclass(frozen=True)
class PathRule:
    """One evader path: ``fractions(task)`` its circles' radii over the arena radius ``[m]``
    (None: no circle), ``start_radius(task, rng)`` the start radii ``[m]`` (m), ``step(e_pos,
    p_pos, eta, task)`` the next positions of every evader (m), alive or not."""

    fractions: Callable[[TaskConfig], np.ndarray] | None
    start_radius: Callable[[TaskConfig, np.random.Generator], np.ndarray]
    step: Callable[[np.ndarray, np.ndarray, np.ndarray, TaskConfig], np.ndarray]


def path_rule(path: str | EvaderPath) -> PathRule:
    """The entry of ``path`` in :data:`EVADER_PATHS` (one for every :class:`EvaderPath`); an
    unknown path is a one-line ValueError naming it."""
    try:
        return EVADER_PATHS[EvaderPath(path)]
    except (ValueError, KeyError):
        allowed = sorted(p.value for p in EVADER_PATHS)
        raise ValueError(f"unknown evader_path {str(path)!r}; expected one of {allowed}") from None


def path_radii(task: TaskConfig) -> np.ndarray:
    """Radius of each evader's circle (m) for the circle and concentric paths, ``[m]``."""
    fractions = path_rule(task.evader_path).fractions
    if fractions is None:
        raise ValueError(f"evader_path {str(task.evader_path)!r} has no circle")
    return fractions(task) * task.arena_radius


def evader_start(task: TaskConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Initial evader positions ``[m, 2]`` (m) and border weights eta ``[m]`` of one environment.

    Repulsive evaders start uniformly (by area) between ``evader_start_radius`` and the border
    less a body radius; circle-path evaders start on their circle at random angles.
    """
    rule = path_rule(task.evader_path)
    angle = rng.uniform(-np.pi, np.pi, size=task.n_evaders)
    radius = rule.start_radius(task, rng)
    eta = rng.uniform(task.eta_min, task.eta_max, size=task.n_evaders)
    return np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=-1), eta


def repulsive_direction(
    e_pos: np.ndarray, p_pos: np.ndarray, eta: np.ndarray, task: TaskConfig
) -> np.ndarray:
    """Unit direction of Eq. 4: sum_j (p_e - p_j) / d_j^2 + eta_e (p_e - b_e) / d_w^2, normalized
    lengths; ``e_pos`` [..., m, 2], ``p_pos`` [..., n, 2], ``eta`` [..., m]."""
    scale = task.arena_radius
    e = e_pos / scale
    diff = e[..., :, None, :] - (p_pos / scale)[..., None, :, :]  # [..., m, n, 2]
    d2 = np.maximum(dot2(diff, diff), _EPS)[..., None]
    push = np.sum(diff / d2, axis=-2)
    radius = norm2(e)[..., None]
    d_w = np.maximum(1.0 - radius, _EPS)
    inward = -e / np.maximum(radius, _EPS)  # (p_e - b_e) / d_w
    force = push + eta[..., None] * inward / d_w
    norm = norm2(force)[..., None]
    return np.where(norm > _EPS, force / np.maximum(norm, _EPS), 0.0)


def _repulsive_step(e_pos: np.ndarray, p_pos: np.ndarray, eta: np.ndarray,
                    task: TaskConfig) -> np.ndarray:
    """``evader_speed * dt`` along Eq. 4; a step that would cross the border stays where it was."""
    new = e_pos + task.evader_speed * task.dt * repulsive_direction(e_pos, p_pos, eta, task)
    crossed = norm2(new) > task.arena_radius - task.body_radius
    return np.where(crossed[..., None], e_pos, new)


def _arc_step(e_pos: np.ndarray, p_pos: np.ndarray, eta: np.ndarray, task: TaskConfig) -> np.ndarray:
    """``evader_speed * dt`` along the arc of each evader's circle, turning ``evader_turn_sign``."""
    radius = norm2(e_pos)
    target_radius = np.broadcast_to(path_radii(task), radius.shape)
    angle = np.arctan2(e_pos[..., 1], e_pos[..., 0])
    angle = angle + task.evader_turn_sign * (task.evader_speed * task.dt) / target_radius
    return np.stack([target_radius * np.cos(angle), target_radius * np.sin(angle)], axis=-1)


EVADER_PATHS: dict[EvaderPath, PathRule] = {
    EvaderPath.CIRCLE: PathRule(_circle_fractions, _circle_radius, _arc_step),
    EvaderPath.CONCENTRIC: PathRule(_concentric_fractions, _circle_radius, _arc_step),
    EvaderPath.REPULSIVE: PathRule(None, _annulus_radius, _repulsive_step),
}


def evader_step(
    e_pos: np.ndarray,
    alive: np.ndarray,
    p_pos: np.ndarray,
    eta: np.ndarray,
    task: TaskConfig,
) -> np.ndarray:
    """New evader positions after one step (m). Captured evaders do not move.

    Circle paths advance along the arc by ``evader_speed * dt``; a repulsive evader moves
    ``evader_speed * dt`` along Eq. 4 and, if that would cross the border, stays where it was
    (Section 3.1: reset to its prior position; its next direction is recomputed from the field).
    """
    new = path_rule(task.evader_path).step(e_pos, p_pos, eta, task)
    return np.where(alive[..., None], new, e_pos)
