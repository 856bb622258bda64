"""Allocation timings (docs/allocation.md): microseconds per environment on a batch.

``bench_allocation()`` returns a dict of JSON-able numbers; ``mamtp bench env2d`` includes it.
Instances follow the task's start distribution (pursuers in the start disc, evaders in the outer
annulus). Each figure is the best of ``repeats`` runs over one batch, divided by the batch size.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from mamtp_mj.rules.allocation import allocate, brute_force_policy3, pairwise_distances, policy3_exact
from mamtp_mj.task import TaskConfig


def _instances(
    rng: np.random.Generator, b: int, n: int, m: int, task: TaskConfig
) -> tuple[np.ndarray, np.ndarray]:
    def disc(k: int, r_in: float, r_out: float) -> np.ndarray:
        r = np.sqrt(rng.uniform(r_in**2, r_out**2, (b, k)))
        phi = rng.uniform(-np.pi, np.pi, (b, k))
        return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=-1)

    outer = task.arena_radius - task.body_radius
    return disc(n, 0.0, task.pursuer_start_radius), disc(m, task.evader_start_radius, outer)


def _per_env_us(fn: Callable[[], object], b: int, repeats: int) -> float:
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - start)
    return round(best / b * 1e6, 3)


def bench_allocation(batch: int = 256, seed: int = 0, repeats: int = 5) -> dict[str, float | int]:
    """Per-environment allocation times in microseconds (single thread), plus brute-force ratios.

    Keys ``policy3_us_{3v3,6v6,9v9,20v15}``, ``policy3_us_9v9_some_captured`` (each target alive
    with probability 0.6), ``policy3_solver_us_{3v3,6v6}`` (``policy3_exact`` alone, without the
    enumeration of tiny cases), ``brute_force_us_{3v3,6v6,9v9}`` (9v9 on a batch of 4),
    ``policy1_us_9v9``, ``policy2_us_9v9``, ``policy3_sample_us_9v9`` (500 samples), and
    ``brute_force_over_policy3_{3v3,6v6,9v9}`` (speed ratios in the same run); ``batch`` and
    ``seed`` stay integers (in JSON too).
    """
    task = TaskConfig()
    rng = np.random.default_rng(seed)
    out: dict[str, float | int] = {"batch": int(batch), "seed": int(seed)}

    def case(n: int, m: int, b: int = batch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        p, t = _instances(rng, b, n, m, task)
        return p, t, np.ones((b, m), dtype=bool)

    for n, m in [(3, 3), (6, 6), (9, 9), (20, 15)]:
        p, t, alive = case(n, m)
        allocate("policy3", p[:2], t[:2], alive[:2])  # warm-up
        out[f"policy3_us_{n}v{m}"] = _per_env_us(
            lambda p=p, t=t, a=alive: allocate("policy3", p, t, a), batch, repeats
        )
    for n in (3, 6):  # the polynomial solver alone (allocate enumerates tiny cases)
        p, t, _ = case(n, n)
        dist = pairwise_distances(p, t)
        out[f"policy3_solver_us_{n}v{n}"] = _per_env_us(
            lambda dist=dist: [policy3_exact(de) for de in dist], batch, repeats
        )
    p, t, _ = case(9, 9)
    alive = rng.random((batch, 9)) < 0.6
    out["policy3_us_9v9_some_captured"] = _per_env_us(
        lambda: allocate("policy3", p, t, alive), batch, repeats
    )
    for n, b in [(3, batch), (6, batch), (9, 4)]:
        p, t, alive = case(n, n, b)
        brute_force_policy3(p[:1], t[:1], alive[:1], max_maps=400_000)  # warm-up, map cache
        out[f"brute_force_us_{n}v{n}"] = _per_env_us(
            lambda p=p, t=t, a=alive: brute_force_policy3(p, t, a, max_maps=400_000),
            b,
            1 if n == 9 else repeats,
        )
        out[f"brute_force_over_policy3_{n}v{n}"] = round(
            out[f"brute_force_us_{n}v{n}"] / out[f"policy3_us_{n}v{n}"], 3
        )
    p, t, alive = case(9, 9)
    for name, strategy in [("policy1", "policy1"), ("policy2", "policy2")]:
        out[f"{name}_us_9v9"] = _per_env_us(
            lambda s=strategy: allocate(s, p, t, alive), batch, repeats
        )
    gen = np.random.default_rng(seed + 1)
    out["policy3_sample_us_9v9"] = _per_env_us(
        lambda: allocate("policy3-sample", p, t, alive, samples=500, rng=gen), batch, repeats
    )
    return out
