"""MuJoCo evaluation: many Pursuit3D episodes, in this process or in forked worker processes.

Episode ``e`` of seed ``s`` starts as episode ``e`` of the 2D evaluation (:func:`episode_seed`),
so the same seeds fly the same starts in 2D and 3D. Each worker takes the next episode id not
yet taken whenever one of the slots of its batched Pursuit3D is free. Every episode's record is the
same whichever process runs it and whatever the batch size.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import Policy, episode_record, episode_seed, summarize
from mamtp_mj.sim3d.pursuit3d import Pursuit3D, SimConfig
from mamtp_mj.task import TaskConfig


def summarize_3d(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The 2D evaluation JSON plus ``crash_rate`` (already there), mean altitude and tracking
    error, and ``safety_engaged_rate``: the share of episodes in which the safety layer changed
    a pursuer's command at least once (in the others no pair came close, and the episode is
    the one flown without the layer, bit for bit)."""
    out = summarize(records)
    out["mean_altitude_error"] = float(np.mean([r["altitude_error"] for r in records]))
    out["mean_tracking_error"] = float(np.mean([r["tracking_error"] for r in records]))
    engaged = [r.get("safety_steps", 0) > 0 for r in records]
    out["safety_engaged_rate"] = float(np.mean(engaged)) if engaged else 0.0
    return out


DEFAULT_BATCH = 16  # environments per worker process (mamtp bench mujoco: eval3d_batch_speedup_b16)
# measured episodes per second of one process at the best batch (mamtp bench mujoco:
# eval3d_episodes_per_s_3v3 / _9v9, 2026-12-20, on the machine at half speed: a safe side);
# a power law in the team size between and beyond
EPISODES_PER_S_3V3 = 1.75
EPISODES_PER_S_9V9 = 0.58
ESTIMATE_ABOVE_S = 20.0  # an evaluation estimated longer than this prints its estimate first


RATES_DT = 0.1  # s, the policy step of the measured rates: a longer step flies more physics


def episodes_per_s(n_pursuers: int, dt: float = RATES_DT) -> float:
    """Modelled 3D episodes per second of one process for teams of ``n_pursuers`` at a policy
    step of ``dt`` s (the physics of a step grows with it: 2 Hz flies 5 times 10 Hz's)."""
    power = math.log(EPISODES_PER_S_9V9 / EPISODES_PER_S_3V3) / math.log(3.0)
    return EPISODES_PER_S_3V3 * (n_pursuers / 3) ** power * RATES_DT / dt


def estimate_s(task: TaskConfig, episodes: int, workers: int) -> float:
    """Modelled wall seconds of ``episodes`` 3D episodes of ``task`` on ``workers`` processes."""
    return episodes / episodes_per_s(task.n_pursuers, task.dt) / max(1, workers)


def run_episodes_3d_ids(task: TaskConfig, policy: Policy, ids: Sequence[int], seed: int,
                        sensors: str = "rtk", sim: SimConfig | None = None,
                        progress: Callable[[int], None] | None = None,
                        batch: int | None = None, threads: int = 1) -> list[dict[str, Any]]:
    """Run the 3D episodes ``ids`` (episode seeds as in the 2D evaluation); one record each.

    ``batch`` environments (default ``DEFAULT_BATCH``) are flown together in one batched
    ``Pursuit3D``: each slot takes the next episode id as soon as its episode ends. The policy
    is called once per environment (a batched call of a torch network is not bitwise the same
    for every batch size), so every record is that of the episode flown alone. ``threads``:
    the arenas' physics steps share this many threads (the same records).
    """
    ids = list(ids)
    queue = ids[::-1]
    records = _run_claimed(task, policy, lambda: queue.pop() if queue else None, seed, sensors,
                           sim, progress, batch, threads)
    return [records[e] for e in ids]


def _run_claimed(task: TaskConfig, policy: Policy, claim: Callable[[], int | None], seed: int,
                 sensors: str, sim: SimConfig | None, progress: Callable[[int], None] | None,
                 batch: int | None, threads: int) -> dict[int, dict[str, Any]]:
    """Fly the episodes that ``claim()`` hands out (an episode id, None when there are no
    more), ``batch`` slots at a time; their records by episode id."""
    first = []
    for _ in range(DEFAULT_BATCH if batch is None else int(batch)):
        e = claim()
        if e is None:
            break
        first.append(e)
    if not first:
        return {}
    env = Pursuit3D(task, sensors=sensors, sim=sim, num_envs=len(first), threads=threads)
    try:
        return _fly_episodes(env, task, policy, first, claim, seed, progress)
    finally:
        env.close()


def _fly_episodes(env: Pursuit3D, task: TaskConfig, policy: Policy, first: list[int],
                  claim: Callable[[], int | None], seed: int,
                  progress: Callable[[int], None] | None) -> dict[int, dict[str, Any]]:
    """The loop of :func:`_run_claimed` over a built environment of B slots."""
    b = env.num_envs
    slot_ep = list(first)
    obs = env.reset(seed=[episode_seed(seed, e) for e in slot_ep])
    alt: list[list[float]] = [[] for _ in range(b)]
    track: list[list[float]] = [[] for _ in range(b)]
    records: dict[int, dict[str, Any]] = {}
    n = task.n_pursuers
    act = np.zeros((b, n))
    while env.active.any():
        run = np.flatnonzero(env.active)
        for k in run:
            act[k] = np.asarray(policy(obs[k:k + 1]), dtype=np.float64).reshape(n)
        obs, _, _, _, info = env.step(act)
        a_err = np.atleast_1d(info["altitude_error"])
        t_err = np.atleast_1d(info["tracking_error"])
        restart, seeds = [], []
        for k in run:
            alt[k].append(float(a_err[k]))
            track[k].append(float(t_err[k]))
            if env.active[k]:
                continue
            e = slot_ep[k]
            records[e] = episode_record(env, int(k), e, int(info["outcome"][k]),
                                        altitude_error=float(np.mean(alt[k])),
                                        tracking_error=float(np.mean(track[k])),
                                        safety_steps=int(info["safety_steps"][k]))
            alt[k], track[k] = [], []
            if progress is not None:
                progress(1)
            nxt = claim()
            if nxt is not None:
                slot_ep[k] = nxt
                restart.append(int(k))
                seeds.append(episode_seed(seed, nxt))
        if restart:
            obs = env.reset_envs(restart, seeds)
    return records


_WORKER: dict[str, Any] = {}


def _worker_run(_: int) -> list[dict[str, Any]]:
    """One worker process (forked: the policy is inherited, not pickled): it claims the next
    unclaimed episode of the shared list whenever a slot is free, so every worker stays busy
    to the end; an episode's record does not depend on which worker flies it."""
    w = _WORKER
    done, claimed, ids = w["done"], w["claimed"], w["ids"]

    def count(k: int) -> None:
        with done.get_lock():
            done.value += k

    def claim() -> int | None:
        with claimed.get_lock():
            i = claimed.value
            if i >= len(ids):
                return None
            claimed.value = i + 1
        return ids[i]

    records = _run_claimed(w["task"], w["policy"], claim, w["seed"], w["sensors"], w["sim"],
                           count, w["batch"], w["threads"])
    return list(records.values())


def evaluate_3d(task: TaskConfig, policy: Policy, episodes: int, seed: int = 0,
                sensors: str = "rtk", sim: SimConfig | None = None,
                progress: bool = False, workers: int | None = None,
                batch: int | None = None, threads: int | None = None) -> dict[str, Any]:
    """The summary (:func:`summarize_3d`, naming the safety filter ``safety`` of ``sim``) of
    :func:`evaluate_3d_records`'s episodes."""
    records = evaluate_3d_records(task, policy, episodes, seed, sensors, sim, progress, workers,
                                  batch, threads)
    return summary_3d(records, sim)


def summary_3d(records: Sequence[dict[str, Any]], sim: SimConfig | None) -> dict[str, Any]:
    """:func:`summarize_3d` of ``records`` naming the safety filter they flew with (``sim``'s;
    None: the default)."""
    return {**summarize_3d(records), "safety": (sim or SimConfig()).safety}


def evaluate_3d_records(task: TaskConfig, policy: Policy, episodes: int, seed: int = 0,
                        sensors: str = "rtk", sim: SimConfig | None = None,
                        progress: bool = False, workers: int | None = None,
                        batch: int | None = None, threads: int | None = None
                        ) -> list[dict[str, Any]]:
    """The records of ``policy``'s ``episodes`` MuJoCo episodes (the 2D evaluation's episode
    seeds), in episode order.

    ``workers`` processes share the episodes (default: one per CPU core, at most 4; 1 runs
    in this process), each taking the next episode whenever one of its ``batch`` slots is free
    (default ``DEFAULT_BATCH``) in one batched ``Pursuit3D`` whose physics steps share
    ``threads`` threads (default: with ``workers`` left out, the cores the processes leave,
    at least 1; with ``workers`` given, 1); every
    episode's result is the same whichever process runs it, whatever the batch and threads.
    With ``progress``, an evaluation estimated above ``ESTIMATE_ABOVE_S`` prints its estimate
    first (stderr), and a bar shows the episodes as they end.
    """
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is not allowed: must be at least 1")
    if batch is not None and int(batch) < 1:
        raise ValueError(f"batch={batch} is not allowed: must be at least 1")
    if threads is not None and int(threads) < 1:
        raise ValueError(f"threads={threads} is not allowed: must be at least 1")
    cores = os.cpu_count() or 1
    chosen = workers is not None  # a caller's count (a Ray unit's one core): no extra threads
    if workers is None:
        workers = max(1, min(4, cores, episodes))
    workers = max(1, min(workers, episodes))
    if "fork" not in mp.get_all_start_methods():
        workers = 1
    if threads is None:
        threads = 1 if chosen else max(1, cores // workers)
    if progress:
        _print_estimate(task, episodes, workers)
    ids = list(range(episodes))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"eval 3d ({sensors})", unit="ep", leave=False)
    try:
        if workers <= 1:
            records = run_episodes_3d_ids(task, policy, ids, seed, sensors, sim,
                                          progress=None if bar is None else bar.update,
                                          batch=batch, threads=threads)
        else:
            records = _in_workers(task, policy, ids, seed, sensors, sim, batch, threads,
                                  workers, bar)
    finally:
        if bar is not None:
            bar.close()
    return records


def _print_estimate(task: TaskConfig, episodes: int, workers: int) -> None:
    wall = estimate_s(task, episodes, workers)
    if wall > ESTIMATE_ABOVE_S:
        minutes = f"{wall / 60:.0f} min" if wall >= 90 else f"{wall:.0f} s"
        print(f"eval 3d: {episodes} episodes of {task.n_pursuers} v {task.n_evaders} on "
              f"{workers} process{'es' if workers > 1 else ''}, about {minutes}", file=sys.stderr)


def _in_workers(task: TaskConfig, policy: Policy, ids: list[int], seed: int, sensors: str,
                sim: SimConfig | None, batch: int | None, threads: int, workers: int,
                bar: Any) -> list[dict[str, Any]]:
    """The episodes ``ids`` in ``workers`` forked processes, each claiming the next episode
    when a slot is free (a shared counter); the bar follows the episodes as they end."""
    ctx = mp.get_context("fork")
    done, claimed = ctx.Value("i", 0), ctx.Value("i", 0)
    _WORKER.clear()
    _WORKER.update(task=task, policy=policy, seed=seed, sensors=sensors, sim=sim, batch=batch,
                   threads=threads, done=done, claimed=claimed, ids=list(ids))
    try:
        with ctx.Pool(workers) as pool:
            result = pool.map_async(_worker_run, range(workers))
            while not result.ready():
                result.wait(0.5)
                if bar is not None:
                    bar.update(done.value - bar.n)
            records = [r for recs in result.get() for r in recs]
    finally:
        _WORKER.clear()
    if bar is not None:
        bar.update(len(records) - bar.n)
    return sorted(records, key=lambda r: r["episode"])
