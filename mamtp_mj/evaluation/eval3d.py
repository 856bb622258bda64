"""MuJoCo evaluation: many Pursuit3D episodes, in this process or in forked worker processes.

Episode ``e`` of seed ``s`` starts as episode ``e`` of the 2D evaluation (:func:`episode_seed`),
so the same seeds fly the same starts in 2D and 3D. Each worker flies a contiguous chunk of the
episode ids, a batch of them at a time in one batched Pursuit3D. Every episode's record is the
same whichever process runs it and whatever the batch size.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from mamtp_mj.evaluation.episodes import Policy, episode_record, episode_seed, summarize
from mamtp_mj.sim3d.pursuit3d import Pursuit3D, SimConfig
from mamtp_mj.task import TaskConfig


def summarize_3d(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """The 2D evaluation JSON plus ``crash_rate`` (already there), mean altitude and tracking error."""
    out = summarize(records)
    out["mean_altitude_error"] = float(np.mean([r["altitude_error"] for r in records]))
    out["mean_tracking_error"] = float(np.mean([r["tracking_error"] for r in records]))
    return out


DEFAULT_BATCH = 16  # environments per worker process (mamtp bench mujoco: eval3d_batch_speedup_b16)


def run_episodes_3d_ids(task: TaskConfig, policy: Policy, ids: Sequence[int], seed: int,
                        sensors: str = "rtk", sim: SimConfig | None = None,
                        progress: Callable[[int], None] | None = None,
                        batch: int | None = None) -> list[dict[str, Any]]:
    """Run the 3D episodes ``ids`` (episode seeds as in the 2D evaluation); one record each.

    ``batch`` environments (default ``DEFAULT_BATCH``) are flown together in one batched
    ``Pursuit3D``: each slot takes the next episode id as soon as its episode ends. The policy
    is called once per environment (a batched call of a torch network is not bitwise the same
    for every batch size), so every record is that of the episode flown alone.
    """
    ids = list(ids)
    if not ids:
        return []
    b = max(1, min(DEFAULT_BATCH if batch is None else int(batch), len(ids)))
    env = Pursuit3D(task, sensors=sensors, sim=sim, num_envs=b)
    slot_ep = list(ids[:b])
    queue = ids[b:][::-1]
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
                                        tracking_error=float(np.mean(track[k])))
            alt[k], track[k] = [], []
            if progress is not None:
                progress(1)
            if queue:
                slot_ep[k] = queue.pop()
                restart.append(int(k))
                seeds.append(episode_seed(seed, slot_ep[k]))
        if restart:
            obs = env.reset_envs(restart, seeds)
    return [records[e] for e in ids]


_WORKER: dict[str, Any] = {}


def _worker_run(chunk: Sequence[int]) -> list[dict[str, Any]]:
    """A chunk of episodes in a worker process (forked: the policy is inherited, not pickled)."""
    w = _WORKER
    return run_episodes_3d_ids(w["task"], w["policy"], chunk, w["seed"], w["sensors"], w["sim"],
                               batch=w["batch"])


def evaluate_3d(task: TaskConfig, policy: Policy, episodes: int, seed: int = 0,
                sensors: str = "rtk", sim: SimConfig | None = None,
                progress: bool = False, workers: int | None = None,
                batch: int | None = None) -> dict[str, Any]:
    """Evaluate ``policy`` for ``episodes`` MuJoCo episodes (the 2D evaluation's episode seeds).

    ``workers`` processes share the episodes (default: one per CPU core, at most 4; 1 runs
    in this process), each a contiguous chunk of episode ids flown ``batch`` at a time
    (default ``DEFAULT_BATCH``) in one batched ``Pursuit3D``; every episode's result is the
    same whichever process runs it and whatever the batch. The summary names the safety
    filter (``safety``, of ``sim``).
    """
    if episodes < 1:
        raise ValueError(f"episodes={episodes} is not allowed: must be at least 1")
    if batch is not None and int(batch) < 1:
        raise ValueError(f"batch={batch} is not allowed: must be at least 1")
    if workers is None:
        workers = max(1, min(4, os.cpu_count() or 1, episodes))
    workers = max(1, min(workers, episodes))
    ids = list(range(episodes))
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=episodes, desc=f"eval 3d ({sensors})", unit="ep", leave=False)
    try:
        if workers <= 1 or "fork" not in mp.get_all_start_methods():
            records = run_episodes_3d_ids(task, policy, ids, seed, sensors, sim,
                                          progress=None if bar is None else bar.update,
                                          batch=batch)
        else:
            _WORKER.clear()
            _WORKER.update(task=task, policy=policy, seed=seed, sensors=sensors, sim=sim,
                           batch=batch)
            chunks = [list(c) for c in np.array_split(np.array(ids), workers) if len(c)]
            chunks = [[int(e) for e in c] for c in chunks]
            with mp.get_context("fork").Pool(workers) as pool:
                records = []
                for recs in pool.imap_unordered(_worker_run, chunks):
                    records.extend(recs)
                    if bar is not None:
                        bar.update(len(recs))
            _WORKER.clear()
            records.sort(key=lambda r: r["episode"])
    finally:
        if bar is not None:
            bar.close()
    return {**summarize_3d(records), "safety": (sim or SimConfig()).safety}
