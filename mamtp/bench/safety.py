"""Benchmark of the safety layer (docs/safety.md): what its filters cost, as ratios.

On the 9v9 task in B arenas (the evaluation's batch) under a random policy,
``safety_filter_over_step``: one ``cbf`` filter call (all B x n pursuers, on the estimated
states of the steps flown) over one MuJoCo policy step with the filter off;
``safety_cbf100_over_step``: the calls of one policy step with ``cbf100`` (one at the step,
one every ``every`` control ticks inside it) over the same step; each time the best of
several. (A whole step with the filter against one without is no fair ratio: the filter
changes the flight, and with it which arenas are still flying.)
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from mamtp_mj.sim3d.pursuit3d import Pursuit3D, SimConfig
from mamtp_mj.sim3d.safety import make_filter
from mamtp_mj.task import TaskConfig


def _step_seconds(task: TaskConfig, safety: str, batch: int, steps: int, seed: int
                  ) -> tuple[float, list[tuple[np.ndarray, np.ndarray, np.ndarray]]]:
    """Best wall time of one policy step (s) and the filter's inputs at each step."""
    env = Pursuit3D(task, seed=[seed + b for b in range(batch)], sim=SimConfig(safety=safety),
                    num_envs=batch)
    env.reset()
    rng = np.random.default_rng(seed)
    n, best, inputs = task.n_pursuers, np.inf, []
    for _ in range(steps):
        nav = env.navigator.state.reshape(batch, -1, 13)[:, :n]
        inputs.append((nav[..., :2].copy(), nav[..., 7:9].copy(), rng.uniform(-1.2, 1.2, (batch, n, 2))))
        actions = rng.uniform(-1, 1, (batch, n))
        start = time.perf_counter()
        env.step(actions)
        best = min(best, time.perf_counter() - start)
    return best, inputs


def _best_call_s(filt, inputs: list[tuple[np.ndarray, ...]], repeats: int) -> float:
    """Best mean wall time (s) of one call of ``filt`` over ``inputs``."""
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for args in inputs:
            filt(*args)
        best = min(best, (time.perf_counter() - start) / len(inputs))
    return best


def bench_safety(quick: bool = False, batch: int = 16, seed: int = 0, repeats: int = 20
                 ) -> dict[str, Any]:
    """The ratios of the module docstring, and the times behind them (microseconds)."""
    task = TaskConfig(n_pursuers=9, n_evaders=9, max_steps=1000)
    steps = 3 if quick else 10
    t_off, inputs = _step_seconds(task, "off", batch, steps, seed)
    t_filter = _best_call_s(make_filter("cbf", task).step, inputs, repeats)
    fast = make_filter("cbf100", task)
    pulled = [(pos, vel, cmd, np.zeros_like(cmd)) for pos, vel, cmd in inputs]
    t_tick = _best_call_s(fast.tick, pulled, repeats)
    ticks = round(task.dt / SimConfig().physics_timestep) // fast.every  # tick calls a step
    t_fast = _best_call_s(fast.step, inputs, repeats) + ticks * t_tick
    return {"safety_filter_over_step": round(t_filter / t_off, 5),
            "safety_cbf100_over_step": round(t_fast / t_off, 5),
            "safety_filter_us_b16_9v9": round(t_filter * 1e6, 1),
            "safety_cbf100_us_b16_9v9": round(t_fast * 1e6, 1),
            "safety_step_off_us_b16_9v9": round(t_off * 1e6, 1), "batch": batch, "steps": steps}
