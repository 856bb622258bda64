"""Target allocation (docs/design.md §5; the paper, Section 4.4.1): which alive target each pursuer chases.

All functions are batched: pursuer positions ``[B, n, 2]``, target positions ``[B, m, 2]`` (any
length unit, metres in the task), ``alive`` ``[B, m]`` bool. An assignment is ``[B, n]`` int64
target indices (into the ``m`` targets); only alive targets are ever assigned, and an
environment with no alive target gets -1 for every pursuer.

Strategies (the ``Allocation`` enum of ``mamtp_mj.task``), with ``a`` alive targets:

- ``policy1``: every pursuer chases the alive target of smallest mean distance to all pursuers.
- ``policy2``: greedy matching by ascending distance, each target at most once while targets
  remain; pursuers left over (``n > a``) take their nearest alive target.
- ``policy3``: exact lexicographic (largest individual distance, then sum) optimum over the valid
  maps: one-to-one (``n == a``), surjective onto the alive targets (``n > a``), injective
  (``n < a``). Polynomial: bottleneck threshold by min-sum assignments (scipy's
  ``linear_sum_assignment``) on the edges under a threshold, see ``docs/allocation.md``;
  tiny cases (at most ``_ENUMERATE_WORK`` map entries, e.g. 4v4) enumerate every valid map,
  vectorized over the batch, which is faster there and equally exact.
- ``policy3-sample``: the paper's variant: ``samples`` random valid maps, the best by the same
  (max, sum) objective.
- ``focus`` (beyond the paper, for evaders faster than the pursuers): every pursuer chases the
  same alive target, the one whose farthest pursuer is nearest (then the smallest summed
  distance), so that the whole team encircles one target at a time.
- ``policy3-no``: the same sampled allocation; the name marks a task that keeps the n <= 6
  collision parameters when n > 6 (the paper's POLICY3-no; ``mamtp_mj.task``).

Ties: POLICY1, POLICY2 and focus break ties by the lowest index (target, then pursuer-target
pair in row-major order); POLICY3 returns one of the optimal maps (which one is unspecified).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache
from itertools import permutations

import numpy as np
from scipy.optimize import linear_sum_assignment

from mamtp_mj.task import Allocation

Strategy = Callable[[np.ndarray, np.ndarray, int, "np.random.Generator | None"], np.ndarray]

_INF = np.inf
_DESCENT_STEPS = 3  # LSA re-solves under a shrinking threshold before switching to bisection
_POWER = 64  # exponent of the upper-bound costs (d / max d) ** _POWER
_LOWER_BOUND_FIRST = True  # try the min-sum map under the lower bound first (n >= a)
_ENUMERATE_WORK = 400  # POLICY3 enumerates (maps x n <= this: n, a <= 4 or so), else solves
_SAMPLE_CHUNK = 4_000_000  # elements of a [chunk, samples, n] block in policy3-sample
_BRUTE_CHUNK = 4_000_000  # elements of a [chunk, maps, n] block in the brute force


# ---------------------------------------------------------------- validation and distances


def _check_inputs(
    pursuer_xy: np.ndarray, target_xy: np.ndarray, alive: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    p = np.asarray(pursuer_xy, dtype=np.float64)
    t = np.asarray(target_xy, dtype=np.float64)
    al = np.asarray(alive)
    if p.ndim != 3 or p.shape[-1] != 2:
        raise ValueError(f"pursuer_xy has shape {p.shape}; expected [B, n, 2]")
    if t.ndim != 3 or t.shape[-1] != 2 or t.shape[0] != p.shape[0]:
        raise ValueError(f"target_xy has shape {t.shape}; expected [B, m, 2] with B={p.shape[0]}")
    if al.shape != t.shape[:2]:
        raise ValueError(f"alive has shape {al.shape}; expected [B, m] = {t.shape[:2]}")
    if al.dtype != np.bool_:
        if not (np.issubdtype(al.dtype, np.integer) and np.all((al == 0) | (al == 1))):
            raise ValueError(f"alive has dtype {al.dtype}; expected bool (or integer 0/1)")
        al = al.astype(bool)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(t))):
        raise ValueError("pursuer_xy or target_xy contain NaN or infinity; expected finite values")
    return p, t, al


def pairwise_distances(pursuer_xy: np.ndarray, target_xy: np.ndarray) -> np.ndarray:
    """Euclidean distances [B, n, m] between [B, n, 2] pursuers and [B, m, 2] targets."""
    p = np.asarray(pursuer_xy, np.float64)
    t = np.asarray(target_xy, np.float64)
    diff = p[:, :, None, :] - t[:, None, :, :]
    return np.sqrt(diff[..., 0] * diff[..., 0] + diff[..., 1] * diff[..., 1])


def _check_distances(dist: np.ndarray, alive: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.asarray(dist, dtype=np.float64)
    if d.ndim != 3:
        raise ValueError(f"dist has shape {d.shape}; expected [B, n, m]")
    dummy = np.zeros(d.shape[:1] + d.shape[2:] + (2,))
    _, _, al = _check_inputs(np.zeros(d.shape[:2] + (2,)), dummy, alive)
    if not np.all(np.isfinite(d)) or np.any(d < 0):
        raise ValueError("dist contains NaN, infinity or negative values; expected finite >= 0")
    return d, al


def _strategy(strategy: str | Allocation) -> Allocation:
    """The strategy named ``strategy``, one with an entry in :data:`STRATEGIES`; else a one-line
    ValueError naming it."""
    try:
        kind = Allocation(strategy)
    except ValueError:
        kind = None
    if kind not in STRATEGIES:
        allowed = [a.value for a in Allocation if a in STRATEGIES]
        raise ValueError(f"unknown allocation strategy {strategy!r}; expected one of {allowed}")
    return kind


# ---------------------------------------------------------------- public API


def allocate(
    strategy: str | Allocation,
    pursuer_xy: np.ndarray,
    target_xy: np.ndarray,
    alive: np.ndarray,
    *,
    samples: int = 500,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """Target index of every pursuer, int64 [B, n] (-1 where an environment has no alive target).

    ``pursuer_xy`` [B, n, 2], ``target_xy`` [B, m, 2] (same length unit), ``alive`` [B, m] bool.
    ``samples`` and ``rng`` (a ``numpy.random.Generator``, required) are used by the sampled
    strategies (``"policy3-sample"``, ``"policy3-no"``) only.
    """
    kind = _strategy(strategy)
    p, t, al = _check_inputs(pursuer_xy, target_xy, alive)
    return _allocate_checked(kind, pairwise_distances(p, t), al, samples, rng)


def allocate_from_distances(
    strategy: str | Allocation,
    dist: np.ndarray,
    alive: np.ndarray,
    *,
    samples: int = 500,
    rng: np.random.Generator | None = None,
) -> np.ndarray:
    """``allocate`` on a given cost matrix ``dist`` [B, n, m] (finite, >= 0), not positions."""
    kind = _strategy(strategy)
    d, al = _check_distances(dist, alive)
    return _allocate_checked(kind, d, al, samples, rng)


def _allocate_checked(
    kind: Allocation,
    d: np.ndarray,
    alive: np.ndarray,
    samples: int,
    rng: np.random.Generator | None,
) -> np.ndarray:
    if kind.sampled:
        if isinstance(samples, bool) or not isinstance(samples, (int, np.integer)) or samples < 1:
            raise ValueError(f"samples={samples!r}; expected an integer >= 1")
        if not isinstance(rng, np.random.Generator):
            raise ValueError(f"rng={rng!r}; {kind.value} needs a numpy.random.Generator")
    b, n, m = d.shape
    if n == 0 or m == 0 or b == 0:
        return np.full((b, n), -1, dtype=np.int64)
    out = STRATEGIES[kind](d, alive, samples, rng)
    out[~alive.any(axis=1)] = -1
    return out


def assignment_cost(
    pursuer_xy: np.ndarray, target_xy: np.ndarray, assignment: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(largest distance [B], summed distance [B]) of ``assignment`` [B, n] (-1 entries count 0)."""
    p = np.asarray(pursuer_xy, dtype=np.float64)
    t = np.asarray(target_xy, dtype=np.float64)
    _check_inputs(p, t, np.ones(t.shape[:2], dtype=bool))
    return assignment_cost_from_distances(pairwise_distances(p, t), assignment)


def assignment_cost_from_distances(
    dist: np.ndarray, assignment: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(largest [B], sum [B]) of ``dist[b, i, assignment[b, i]]`` over pursuers i (-1 counts 0)."""
    d = np.asarray(dist, dtype=np.float64)
    a = np.asarray(assignment)
    if d.ndim != 3 or a.shape != d.shape[:2] or not np.issubdtype(a.dtype, np.integer):
        raise ValueError(f"assignment has shape {a.shape} dtype {a.dtype}; expected int [B, n]")
    if np.any((a < -1) | (a >= d.shape[2])):
        raise ValueError(f"assignment has indices outside [-1, {d.shape[2]}); expected targets")
    if d.shape[2] == 0:
        z = np.zeros(d.shape[0])
        return z, z.copy()
    cost = np.take_along_axis(d, np.maximum(a, 0)[..., None], axis=2)[..., 0]
    cost = np.where(a >= 0, cost, 0.0)
    if cost.shape[1] == 0:
        return np.zeros(d.shape[0]), np.zeros(d.shape[0])
    return cost.max(axis=1), cost.sum(axis=1)


# ---------------------------------------------------------------- POLICY1 and POLICY2


def _policy1(d: np.ndarray, alive: np.ndarray) -> np.ndarray:
    mean = np.where(alive, d.mean(axis=1), _INF)  # [B, m]
    best = np.argmin(mean, axis=1)  # lowest index among ties
    return np.repeat(best[:, None], d.shape[1], axis=1).astype(np.int64)


def _focus(d: np.ndarray, alive: np.ndarray) -> np.ndarray:
    """Every pursuer on the alive target of lexicographically smallest (largest pursuer
    distance, summed distance); the lowest index among exact ties."""
    top = np.where(alive, d.max(axis=1), _INF)  # [B, m]
    total = np.where(alive & (top == top.min(axis=1, keepdims=True)), d.sum(axis=1), _INF)
    best = np.argmin(total, axis=1)
    return np.repeat(best[:, None], d.shape[1], axis=1).astype(np.int64)


def _policy2(d: np.ndarray, alive: np.ndarray) -> np.ndarray:
    b, n, m = d.shape
    masked = np.where(alive[:, None, :], d, _INF)
    w = masked.copy()
    out = np.full((b, n), -1, dtype=np.int64)
    rows = np.arange(b)
    for _ in range(min(n, m)):
        k = np.argmin(w.reshape(b, n * m), axis=1)  # row-major: lowest (pursuer, target) on ties
        i, j = np.divmod(k, m)
        ok = np.isfinite(w[rows, i, j])
        if not ok.any():
            break
        rb, ri, rj = rows[ok], i[ok], j[ok]
        out[rb, ri] = rj
        w[rb, ri, :] = _INF
        w[rb, :, rj] = _INF
    nearest = np.argmin(masked, axis=2)
    return np.where(out < 0, nearest, out)


# ---------------------------------------------------------------- POLICY3 (exact)


def _policy3(d: np.ndarray, alive: np.ndarray) -> np.ndarray:
    b, n, m = d.shape
    out = np.full((b, n), -1, dtype=np.int64)
    n_alive = alive.sum(axis=1)
    # Lower bounds on the bottleneck, for the whole batch at once: every pursuer uses an edge,
    # and when n >= a every alive target receives one too.
    low = np.where(alive[:, None, :], d, _INF).min(axis=2).max(axis=1)
    col_low = np.where(alive, d.min(axis=1), -_INF).max(axis=1)
    low = np.where(n >= n_alive, np.maximum(low, col_low), low)
    for a in np.unique(n_alive):
        a = int(a)
        if a == 0:
            continue
        envs = np.flatnonzero(n_alive == a)
        if count_valid_maps(n, a) * n <= _ENUMERATE_WORK:  # tiny: enumerate, batch-vectorized
            cols = np.argsort(~alive[envs], axis=1, kind="stable")[:, :a]
            sub = np.take_along_axis(d[envs], cols[:, None, :], axis=2)
            out[envs] = np.take_along_axis(cols, _enumerate(sub), axis=1)
        elif a == m:
            for e in envs:
                out[e] = policy3_exact(d[e], float(low[e]))
        else:
            for e in envs:
                cols = np.flatnonzero(alive[e])
                out[e] = cols[policy3_exact(d[e][:, cols], float(low[e]))]
    return out


def policy3_exact(d: np.ndarray, low: float | None = None) -> np.ndarray:
    """Exact POLICY3 map of one environment: ``d`` [n, a] distances to the a >= 1 alive targets.

    Returns int64 [n] column indices minimising (largest d, then sum) over the valid maps
    (one-to-one n == a, surjective n > a, injective n < a). ``low``: a lower bound on the
    bottleneck (computed when None). The steps are explained in docs/allocation.md.
    """
    n, a = d.shape
    if a == 1:
        return np.zeros(n, dtype=np.int64)
    if n == 1:
        return np.array([np.argmin(d[0])], dtype=np.int64)
    if low is None:
        low = float(d.min(axis=1).max())
        if n >= a:
            low = max(low, float(d.min(axis=0).max()))
    if _LOWER_BOUND_FIRST and n >= a:
        trial = _minsum(d, low, strict=False)
        if trial is not None:
            return trial[0]  # the min-sum map on the edges <= a lower bound: optimal
    # Upper bound: min-sum of (d / max d)^64 nearly minimises the largest edge (valid map).
    scale = float(d.max())
    sol, top = _minsum((d / scale) ** _POWER if scale > 0 else d, None, lengths=d)
    minsum = False  # whether sol is a min-sum map on the edges <= top
    for _ in range(_DESCENT_STEPS):
        if top <= low:  # low <= bottleneck <= top
            return sol if minsum else _minsum(d, top, strict=False)[0]
        if np.count_nonzero(d == top) == 1:
            # One edge equals top: penalise it. A map avoiding it exists iff the min-sum map
            # avoids it; otherwise every valid map uses it once and the sum is exact.
            sol, new_top = _minsum(d, top, penalty=True)
            if new_top == top:
                return sol
            top, minsum = new_top, True
            continue
        trial = _minsum(d, top)
        if trial is None:  # nothing valid strictly below top: top is the bottleneck
            return sol if minsum else _minsum(d, top, strict=False)[0]
        (sol, top), minsum = trial, True
    # Bisection over the distinct distances in [low, top) (feasibility is monotone).
    vals = np.unique(d[(d >= low) & (d < top)])
    lo, hi = -1, vals.size  # vals[lo] infeasible (-1: none known), vals[hi] == top (size: top)
    while hi - lo > 1:
        mid = (lo + hi) // 2
        trial = _minsum(d, vals[mid], strict=False)
        if trial is None:
            lo = mid
        else:
            (sol, top), minsum = trial, True
            hi = int(np.searchsorted(vals, top))
    return sol if minsum else _minsum(d, top, strict=False)[0]


def _minsum(
    d: np.ndarray,
    threshold: float | None,
    strict: bool = True,
    penalty: bool = False,
    lengths: np.ndarray | None = None,
) -> tuple[np.ndarray, float] | None:
    """Min-sum valid map using only edges < threshold (<= when not strict); None if there is none.

    Returns (columns [n], largest used ``lengths``, default ``d``). ``penalty``: edges equal to
    the threshold are allowed at cost d + P, P > n max(d). n > a uses the n x n reduction: a
    target columns plus n - a free columns whose cost is the pursuer's cheapest allowed target.
    Forbidden edges cost infinity; scipy refuses a matrix with no finite valid map (exact test).
    """
    n, a = d.shape
    if threshold is None:
        cost = d
    elif penalty:
        big = 2.0 * n * float(d.max()) + 1.0
        cost = np.where(d < threshold, d, np.where(d == threshold, d + big, _INF))
    else:
        cost = np.where((d >= threshold) if strict else (d > threshold), _INF, d)
    if n > a:
        near = np.argmin(cost, axis=1)
        free = cost[_arange(n), near]
        cost = np.concatenate([cost, np.repeat(free[:, None], n - a, axis=1)], axis=1)
    try:
        rows, col = linear_sum_assignment(cost)
    except ValueError:  # infeasible: no valid map on the allowed edges
        return None
    if n > a:
        col = np.where(col < a, col, near)
    return col, float((d if lengths is None else lengths)[rows, col].max())


@cache
def _arange(n: int) -> np.ndarray:
    return np.arange(n)


# ---------------------------------------------------------------- POLICY3-sample


def _policy3_sample(
    d: np.ndarray, alive: np.ndarray, samples: int, rng: np.random.Generator
) -> np.ndarray:
    """Best of ``samples`` random valid maps per environment, by (max, sum).

    A random map: a random arrangement of the a alive targets fills positions 0..min(n, a)-1;
    when n > a the positions a..n-1 get uniform alive targets; pursuers take the positions in a
    random order (n > a). Every valid map has a positive probability; the draw is not uniform
    over surjections. Environments are grouped by their number of alive targets.
    """
    b, n, m = d.shape
    out = np.full((b, n), -1, dtype=np.int64)
    n_alive = alive.sum(axis=1)
    for a in np.unique(n_alive):
        a = int(a)
        if a == 0:
            continue
        envs = np.flatnonzero(n_alive == a)
        cols = np.argsort(~alive[envs], axis=1, kind="stable")[:, :a]  # alive targets, in order
        sub = np.take_along_axis(d[envs], cols[:, None, :], axis=2)  # [G, n, a]
        chunk = max(1, _SAMPLE_CHUNK // (samples * max(n, a)))
        for s in range(0, len(envs), chunk):
            g = sub[s : s + chunk]
            maps = _random_maps(rng, len(g), samples, n, a)
            best = maps[np.arange(len(g)), _best_map(g, maps)]  # [G, n] columns of sub
            out[envs[s : s + chunk]] = np.take_along_axis(cols[s : s + chunk], best, axis=1)
    return out


def _random_maps(rng: np.random.Generator, g: int, samples: int, n: int, a: int) -> np.ndarray:
    """[g, samples, n] random valid maps of n pursuers onto a targets (see ``_policy3_sample``)."""
    order = rng.permuted(np.broadcast_to(np.arange(a), (g, samples, a)), axis=2)
    if n <= a:
        return order[..., :n]
    extra = rng.integers(0, a, (g, samples, n - a))
    slots = np.concatenate([order, extra], axis=2)
    seats = rng.permuted(np.broadcast_to(np.arange(n), (g, samples, n)), axis=2)
    return np.take_along_axis(slots, seats, axis=2)


def _best_map(d: np.ndarray, maps: np.ndarray) -> np.ndarray:
    """Index [g] of the lexicographic (max, sum) best of ``maps`` [g, k, n] on ``d`` [g, n, a]
    (the first among exact ties)."""
    g, k, n = maps.shape
    a = d.shape[2]
    flat = (maps + (np.arange(n) * a)[None, None, :]).reshape(g, k * n)
    cost = np.take_along_axis(d.reshape(g, n * a), flat, axis=1).reshape(g, k, n)
    top = cost.max(axis=2)
    total = cost.sum(axis=2)
    total = np.where(top == top.min(axis=1, keepdims=True), total, _INF)
    return np.argmin(total, axis=1)


# ---------------------------------------------------------------- brute-force oracle


def count_valid_maps(n: int, a: int) -> int:
    """Number of valid POLICY3 maps of n pursuers onto a alive targets."""
    if a == 0 or n == 0:
        return 1
    if n <= a:
        return math.perm(a, n)
    # surjections: inclusion-exclusion
    return sum((-1) ** k * math.comb(a, k) * (a - k) ** n for k in range(a + 1))


@cache
def valid_maps(n: int, a: int) -> np.ndarray:
    """Every valid map of n pursuers onto a >= 1 targets, int64 [K, n] (read-only, cached)."""
    if n <= a:
        maps = np.array(list(permutations(range(a), n)), dtype=np.int64).reshape(-1, n)
    else:
        codes = np.arange(a**n, dtype=np.int64)
        maps = (codes[:, None] // (a ** np.arange(n, dtype=np.int64))[None, :]) % a
        covered = np.ones(len(maps), dtype=bool)
        for j in range(a):
            covered &= np.any(maps == j, axis=1)
        maps = maps[covered]
    maps.setflags(write=False)
    return maps


def brute_force_policy3(
    pursuer_xy: np.ndarray,
    target_xy: np.ndarray,
    alive: np.ndarray,
    *,
    max_maps: int = 1_000_000,
) -> np.ndarray:
    """POLICY3 by enumerating every valid map (the test oracle), int64 [B, n]; small n, m only.

    Raises ValueError when an environment would need more than ``max_maps`` maps enumerated.
    """
    p, t, al = _check_inputs(pursuer_xy, target_xy, alive)
    return brute_force_policy3_from_distances(pairwise_distances(p, t), al, max_maps=max_maps)


def brute_force_policy3_from_distances(
    dist: np.ndarray, alive: np.ndarray, *, max_maps: int = 1_000_000
) -> np.ndarray:
    """``brute_force_policy3`` on a given cost matrix ``dist`` [B, n, m]."""
    d, al = _check_distances(dist, alive)
    b, n, m = d.shape
    out = np.full((b, n), -1, dtype=np.int64)
    if n == 0 or m == 0:
        return out
    n_alive = al.sum(axis=1)
    for a in np.unique(n_alive):
        a = int(a)
        if a == 0:
            continue
        size = a**n if n > a else math.perm(a, n)
        if size > max_maps:
            raise ValueError(f"brute force over {size} maps (n={n}, a={a}); at most {max_maps}")
        envs = np.flatnonzero(n_alive == a)
        cols = np.argsort(~al[envs], axis=1, kind="stable")[:, :a]  # alive targets, in order
        sub = np.take_along_axis(d[envs], cols[:, None, :], axis=2)  # [G, n, a]
        out[envs] = np.take_along_axis(cols, _enumerate(sub), axis=1)
    return out


def _enumerate(d: np.ndarray) -> np.ndarray:
    """The (max, sum) best of every valid map, [G, n] columns, for ``d`` [G, n, a] (a >= 1)."""
    g, n, a = d.shape
    maps = valid_maps(n, a)
    chunk = max(1, _BRUTE_CHUNK // (len(maps) * n))
    out = np.empty((g, n), dtype=np.int64)
    for s in range(0, g, chunk):
        part = d[s : s + chunk]
        k = _best_map(part, np.broadcast_to(maps, (len(part),) + maps.shape))
        out[s : s + chunk] = maps[k]
    return out


# ---------------------------------------------------------------- the registry


def _unsampled(rule: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Strategy:
    """A strategy that draws nothing: ``samples`` and ``rng`` are not used."""
    def run(d: np.ndarray, alive: np.ndarray, samples: int, rng: np.random.Generator | None) -> np.ndarray:
        return rule(d, alive)

    run.__name__ = rule.__name__
    return run


def _sampled(d: np.ndarray, alive: np.ndarray, samples: int, rng: np.random.Generator | None) -> np.ndarray:
    """The sampled POLICY3 (``samples`` and ``rng`` checked by the caller)."""
    return _policy3_sample(d, alive, int(samples), rng)


# every Allocation -> its rule on distances [B, n, m] and alive [B, m], given samples and rng
STRATEGIES: dict[Allocation, Strategy] = {
    Allocation.POLICY1: _unsampled(_policy1),
    Allocation.POLICY2: _unsampled(_policy2),
    Allocation.POLICY3: _unsampled(_policy3),
    Allocation.POLICY3_SAMPLE: _sampled,
    Allocation.FOCUS: _unsampled(_focus),
    Allocation.POLICY3_NO: _sampled,  # the same draw; the name marks other task defaults
}
