"""Safety layer of the MuJoCo command chain (beyond the paper; docs/safety.md).

A filter keeps every pair of pursuer quads apart by ``distance`` (the collision distance plus a
margin), from the *estimated* states, whatever the policy commands, by the smallest change to
each pursuer's commanded velocity. It runs once per policy step, on the 2D velocity that the
controller both tracks and integrates into its reference (so the position loop moves with it).

``cbf``: the safety barrier certificate of double integrators (Wang, Ames, Egerstedt 2017).
Each quad is modelled as v' = u, its acceleration u = (v_cmd - v) / tau reached through the
velocity loop (time constant ``tau``), braking at ``brake`` (m/s^2). For the pair (i, j), with
dp = p_i - p_j, d = |dp|, n = dp / d, dv = v_i - v_j, d' = n . dv:

    h = sqrt(2 (2 brake) (d - distance)) + d'        (>= 0: the pair can still stop in time)
    h' >= -gamma h  <=>  n . (u_i - u_j) >= -beta,
    beta = gamma h + 2 brake d' / sqrt(2 (2 brake) (d - distance)) + (|dv|^2 - d'^2) / d.

Each quad takes half of every pair constraint (n . u_i >= -beta / 2; the other the mirror
image), which in its velocity command is one half-plane. Its command is projected exactly onto
the intersection of its half-planes: in the plane the projection lies on at most two of their
edges, so every candidate (the command, its projection onto each edge, each pair of edges'
corner) is formed at once, over all arenas and quads, and the nearest feasible one is kept.
Where none is feasible the quad brakes (command 0 m/s). Pairs farther apart than ``reach`` m
are ignored, and a quad whose half-planes all hold keeps its command bit for bit.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from mamtp.controllers.tracking import Gains

from mamtp_mj.sim3d.safety_compiled import compiled_cbf
from mamtp_mj.task import TaskConfig

SafetyFilter = Callable[..., np.ndarray]  # (pos, vel, cmd[, pull]) -> cmd', each [..., n, 2]
_TOL = 1e-9  # m/s: a half-plane holds within this (the corners and edges are computed)


@dataclass(frozen=True)
class CbfParams:
    """Parameters of the ``cbf`` filter (m, s, m/s^2, 1/s)."""

    distance: float = 0.30  # m: kept between two pursuers' centres (body_diameter 0.2 + 0.1)
    brake: float = 2.0  # m/s^2: deceleration each quad is assumed to manage
    gamma: float = 3.0  # 1/s: how fast h may fall toward 0 (h' >= -gamma h)
    tau: float = 0.3  # s: the velocity loop's time constant (u = (v_cmd - v) / tau)
    reach: float = 1.5  # m: pairs farther apart are never constrained
    max_speed: float = float("inf")  # m/s: a filtered command is scaled down to this speed

    def __post_init__(self) -> None:
        for name in ("distance", "brake", "gamma", "tau"):
            if not getattr(self, name) > 0:
                raise ValueError(f"cbf {name}={getattr(self, name)!r} is not allowed: must be > 0")
        if not self.reach > self.distance:
            raise ValueError(f"cbf reach={self.reach!r} is not allowed: must exceed distance "
                             f"{self.distance}")


def barrier(pos: np.ndarray, vel: np.ndarray, p: CbfParams) -> np.ndarray:
    """h [..., n, n] (m/s) of every pair (inf on the diagonal): h >= 0 where the pair, braking
    at ``brake`` each, still stops ``distance`` apart; negative inside ``distance``."""
    dp = pos[..., :, None, :] - pos[..., None, :, :]
    dv = vel[..., :, None, :] - vel[..., None, :, :]
    d = np.sqrt(np.sum(dp * dp, axis=-1))
    eye = np.eye(pos.shape[-2], dtype=bool)
    safe_d = np.where(eye, 1.0, np.maximum(d, 1e-9))
    closing = np.sum(dp * dv, axis=-1) / safe_d
    gap = safe_d - p.distance
    h = np.sign(gap) * np.sqrt(4.0 * p.brake * np.abs(gap)) + closing
    return np.where(eye, np.inf, h)


def half_planes(pos: np.ndarray, vel: np.ndarray, p: CbfParams,
                pull: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each quad's half of every pair constraint as a half-plane of its velocity command
    ``g . v_cmd <= c``: returns ``g`` [..., n, n, 2] (row i, column j: the pair (i, j); unit
    vectors), ``c`` [..., n, n] m/s and the mask [..., n, n] of the constrained pairs
    (near, i != j). ``pos``, ``vel`` [..., n, 2]: estimated positions (m), velocities (m/s);
    ``pull`` [..., n, 2] (m/s^2, default 0): the acceleration a quad gets whatever its
    velocity command (the controller's pull toward its reference), u = pull + (v_cmd - v) / tau."""
    dp = pos[..., :, None, :] - pos[..., None, :, :]
    dv = vel[..., :, None, :] - vel[..., None, :, :]
    d = np.sqrt(np.sum(dp * dp, axis=-1))
    n_quads = pos.shape[-2]
    near = (d < p.reach) & ~np.eye(n_quads, dtype=bool)
    safe_d = np.where(near, np.maximum(d, 1e-9), 1.0)
    # two quads at one point: apart along x, the lower index to -x
    tie = np.sign(np.arange(n_quads)[:, None] - np.arange(n_quads)[None, :])
    unit = np.where((d > 1e-9)[..., None], dp / safe_d[..., None],
                    np.stack([tie, np.zeros_like(tie)], axis=-1))
    closing = np.sum(unit * dv, axis=-1)  # d' (m/s), < 0 when approaching
    room = np.sqrt(4.0 * p.brake * np.maximum(safe_d - p.distance, 1e-4))
    h = room + closing
    beta = (p.gamma * h + 2.0 * p.brake * closing / room
            + (np.sum(dv * dv, axis=-1) - closing**2) / safe_d)
    # n . (pull + (v_cmd - v) / tau) >= -beta / 2
    #   <=>  -n . v_cmd <= tau beta / 2 + tau n . pull - n . v
    c = 0.5 * p.tau * beta - np.sum(unit * vel[..., :, None, :], axis=-1)
    if pull is not None:
        c = c + p.tau * np.sum(unit * pull[..., :, None, :], axis=-1)
    return -unit, np.where(near, c, 1.0), near


def project_half_planes(x: np.ndarray, g: np.ndarray, c: np.ndarray, mask: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Euclidean projection of each point ``x`` [..., 2] onto {y : g_k . y <= c_k for the k in
    ``mask``}; ``g`` [..., K, 2] unit vectors, ``c``, ``mask`` [..., K]. Returns the projection
    (``x`` itself, bit for bit, where every half-plane holds) and ``feasible`` [...]; where the
    set is empty the point is returned unchanged and ``feasible`` is False. The candidates are
    formed only for the points outside (most quads, most steps, are inside: their rows cost
    one product)."""
    slack = np.sum(g * x[..., None, :], axis=-1) - c  # [..., K]
    inside = np.all((slack <= _TOL) | ~mask, axis=-1)
    out, feasible = x.copy(), np.ones(inside.shape, dtype=bool)
    outside = ~inside
    if outside.any():
        # only each point's constrained half-planes, in their order (the others hold anyway)
        m = mask[outside]
        order = np.argsort(~m, axis=-1, kind="stable")[:, : int(m.sum(axis=-1).max())]

        def take(a: np.ndarray) -> np.ndarray:
            return np.take_along_axis(a, order if a.ndim == 2 else order[..., None], axis=1)

        out[outside], feasible[outside] = _project_outside(
            x[outside], take(g[outside]), take(c[outside]), take(m), take(slack[outside]))
    return out, feasible


def _project_outside(x: np.ndarray, g: np.ndarray, c: np.ndarray, mask: np.ndarray,
                     viol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`project_half_planes` of points [P, 2] outside their set (``viol`` [P, K]:
    ``g . x - c``): the nearest feasible candidate, or ``x`` unchanged and not feasible."""
    def holds(y: np.ndarray) -> np.ndarray:  # y [..., C, 2] -> [..., C]
        slack = np.sum(y[..., :, None, :] * g[..., None, :, :], axis=-1) - c[..., None, :]
        return np.all((slack <= _TOL) | ~mask[..., None, :], axis=-1)

    # one edge: x moved onto line k
    edge = x[..., None, :] - np.maximum(viol, 0.0)[..., None] * g
    # two edges: the corner of lines k and l (g_k . y = c_k, g_l . y = c_l)
    gk, gl = g[..., :, None, :], g[..., None, :, :]
    det = gk[..., 0] * gl[..., 1] - gk[..., 1] * gl[..., 0]
    ok = (np.abs(det) > 1e-9) & mask[..., :, None] & mask[..., None, :]
    sdet = np.where(ok, det, 1.0)
    ck, cl = c[..., :, None], c[..., None, :]
    corner = np.stack([(ck * gl[..., 1] - cl * gk[..., 1]) / sdet,
                       (gk[..., 0] * cl - gl[..., 0] * ck) / sdet], axis=-1)
    k = g.shape[-2]
    cand = np.concatenate([edge, corner.reshape(*corner.shape[:-3], k * k, 2)], axis=-2)
    valid = np.concatenate([mask & (viol > 0), ok.reshape(*ok.shape[:-2], k * k)], axis=-1)
    valid &= holds(cand)
    dist = np.where(valid, np.sum((cand - x[..., None, :]) ** 2, axis=-1), np.inf)
    best = np.take_along_axis(cand, np.argmin(dist, axis=-1)[..., None, None], axis=-2)[..., 0, :]
    feasible = valid.any(axis=-1)
    return np.where(feasible[..., None], best, x), feasible


def cbf_filter(params: CbfParams, compiled: bool = True) -> SafetyFilter:
    """The ``cbf`` filter: ``(pos, vel, cmd[, pull]) -> cmd'``, each [..., n, 2] (m, m/s,
    m/s, m/s^2), over any leading batch axes (arenas); an infeasible quad's command is 0 m/s
    (it brakes), a changed one is scaled down to ``max_speed``. ``compiled``: the same
    arithmetic in one C call (``safety_compiled``, bit for bit), where it can be compiled;
    otherwise, or with False, the numpy functions of this module."""
    if compiled:
        fast = compiled_cbf(params.distance, params.brake, params.gamma, params.tau,
                            params.reach, params.max_speed, _TOL)
        if fast is not None:
            return fast

    def apply(pos: np.ndarray, vel: np.ndarray, cmd: np.ndarray,
              pull: np.ndarray | None = None) -> np.ndarray:
        g, c, near = half_planes(pos, vel, params, pull)
        out, feasible = project_half_planes(cmd, g, c, near)
        out = np.where(feasible[..., None], out, 0.0)
        if np.isfinite(params.max_speed):  # a changed command at most max_speed
            speed = np.linalg.norm(out, axis=-1, keepdims=True)
            changed = np.any(out != cmd, axis=-1, keepdims=True)
            scale = np.minimum(1.0, params.max_speed / np.maximum(speed, 1e-12))
            out = np.where(changed & (scale < 1.0), out * scale, out)
        return out

    return apply


@dataclass(frozen=True)
class SafetyLayer:
    """What a filter name puts into the command chain: ``step`` on the 2D velocity once per
    policy step; ``tick`` (if any) on the pursuers' velocity set-points inside the step, every
    ``every`` control ticks, at the states predicted ``lead`` s ahead and with the
    controller's pull toward its reference."""

    step: SafetyFilter
    tick: SafetyFilter | None = None
    every: int = 0  # control ticks between two ``tick`` calls
    lead: float = 0.0  # s: the tick filter judges the pairs this far ahead


def _off(task: TaskConfig) -> SafetyLayer | None:
    return None


def _cbf(task: TaskConfig) -> SafetyLayer:
    return SafetyLayer(cbf_filter(CbfParams(distance=task.body_diameter + 0.1)))


def _cbf100(task: TaskConfig, every: int = 5, lead: float = 0.12, max_speed: float = 1.5
            ) -> SafetyLayer:
    """``cbf`` plus the same barrier every ``every`` control ticks (100 Hz at 500 Hz control)
    on the velocity set-points: each quad modelled as its velocity loop is (time constant 1 /
    Kv, plus the pull of its reference), the pairs judged at the states ``lead`` s ahead at
    the acceleration of the present tilt (the attitude and motor lag before a new command
    acts), every filtered command at most ``max_speed`` m/s."""
    gains, distance = Gains(), task.body_diameter + 0.1
    tick = CbfParams(distance=distance, tau=1.0 / (2 * gains.zeta_xy * gains.omega_xy),
                     max_speed=max_speed)
    step = CbfParams(distance=distance, max_speed=max_speed)
    return SafetyLayer(cbf_filter(step), cbf_filter(tick), every=every, lead=lead)


FILTERS: dict[str, Callable[[TaskConfig], SafetyLayer | None]] = {
    "off": _off, "cbf": _cbf, "cbf100": _cbf100}
DEFAULT = "cbf100"  # the filter the measurements favour (docs/safety.md, "Which default")


def check_name(name: str) -> str:
    """``name`` if it is a filter, else ValueError (one line naming it and the choices)."""
    if name not in FILTERS:
        raise ValueError(f"safety={name!r} is not allowed: one of {', '.join(FILTERS)}")
    return name


def make_filter(name: str, task: TaskConfig) -> SafetyLayer | None:
    """The filter ``name`` for ``task`` (None for ``off``)."""
    return FILTERS[check_name(name)](task)
