"""``mamtp bench train``: training speed at the shipped settings, the batching speed-up, and
the speed-up of training the seeds of a sweep cell side by side (``seed_batch_speedup_4``).

Every figure is measured in the same call; speeds of alternatives are given beside a baseline
measured in the same run (ratios), never against a stored number.
"""

from __future__ import annotations

import json
import os
import tempfile
import time
from importlib import resources
from pathlib import Path
from typing import Any

import torch

from mamtp.bench.loop_matd3 import LoopMATD3
from mamtp.bench.threads import torch_threads
from mamtp.training.config import TrainConfig, load_config
from mamtp.training.matd3 import MATD3, StackedMATD3, actor_prior_skip
from mamtp.training.replay import Batch

SHIPPED_CONFIG = Path(str(resources.files("mamtp.configs") / "train" / "3v3_dao_matd3_pn.toml"))
SHIPPED_RUN = Path(str(resources.files("mamtp.training") / "shipped" / "run.json"))


def _random_batch(gen: torch.Generator, b: int, n: int, d: int, device: str) -> Batch:
    t = (torch.randn(b, n, d, generator=gen), torch.rand(b, n, generator=gen) * 2 - 1,
         torch.randn(b, n, generator=gen), torch.randn(b, n, d, generator=gen),
         (torch.rand(b, generator=gen) < 0.05).float())
    return Batch(*(x.to(device) for x in t))


def updates_per_second(
    cfg: TrainConfig, n: int, obs_dim: int, seconds: float = 2.0, rounds: int = 4,
    actor_skip: tuple[float, ...] | None = None,
) -> dict[str, float]:
    """Gradient updates/s of the batched update and of the per-agent loop, interleaved in
    ``rounds`` slices so that both see the same machine load (``actor_skip``: the config's
    prior, as ``mamtp.training.matd3.actor_prior_skip`` gives it)."""
    agent = MATD3(n, obs_dim, cfg, seed=0, actor_skip=actor_skip)
    loop = LoopMATD3(agent)
    gen = torch.Generator().manual_seed(0)
    batches = [_random_batch(gen, cfg.batch_size, n, obs_dim, cfg.device) for _ in range(8)]
    noise = agent.smoothing_noise(cfg.batch_size)
    counts = {"batched": 0, "loop": 0}
    times = {"batched": 0.0, "loop": 0.0}
    for fn in (agent.update, loop.update):  # warm-up
        fn(batches[0], noise)
    for _ in range(rounds):
        for name, fn in (("batched", agent.update), ("loop", loop.update)):
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds / rounds:
                fn(batches[counts[name] % 8], noise)
                counts[name] += 1
            times[name] += time.perf_counter() - t0
    b, lp = counts["batched"] / times["batched"], counts["loop"] / times["loop"]
    return {"updates_per_s_batched": b, "updates_per_s_loop": lp, "batching_speedup": b / lp}


def seed_batch_speedup(seeds: int = 4, episodes: int = 300, config: Path = SHIPPED_CONFIG
                       ) -> dict[str, Any]:
    """Wall time of ``seeds`` seeds trained one after another alone (``train``) over that of
    the same seeds side by side (``train_side_by_side``), same ``episodes`` (evaluation and
    checkpoints left out but at the end), one torch thread, measured in this call."""
    from mamtp.training.run import train
    from mamtp.training.side_by_side import train_side_by_side

    task, cfg = load_config(config)
    cfg = cfg.replace(episodes=episodes, eval_every=10**9, eval_episodes=1,
                      checkpoint_every=10**9, threads=1)
    alone: list[dict[str, Any]] = []
    t_alone = 0.0
    with torch_threads(), tempfile.TemporaryDirectory() as tmp:  # train() sets its own

        def run_alone(seed_list: range) -> None:
            nonlocal t_alone
            t0 = time.perf_counter()
            alone.extend(train((task, cfg), Path(tmp) / f"alone{s}", seed=s, progress=False)
                         for s in seed_list)
            t_alone += time.perf_counter() - t0

        run_alone(range(seeds // 2))  # half before, half after: both see the same load
        t0 = time.perf_counter()
        side = train_side_by_side((task, cfg), [Path(tmp) / f"side{s}" for s in range(seeds)],
                                  list(range(seeds)))
        t_side = time.perf_counter() - t0
        run_alone(range(seeds // 2, seeds))
    if [r["updates"] for r in alone] != [r["updates"] for r in side]:
        raise RuntimeError("side-by-side runs differ from the runs alone (update counts)")
    return {f"seed_batch_speedup_{seeds}": t_alone / t_side,
            "seed_batch_config": Path(config).name, "seed_batch_episodes": episodes,
            "seed_batch_alone_s": t_alone, "seed_batch_side_by_side_s": t_side,
            "seed_batch_updates_per_seed": [r["updates"] for r in side],
            "load_average_1min": os.getloadavg()[0], "cpu_count": os.cpu_count()}


def stacked_update_speedup(cfg: TrainConfig, n: int, obs_dim: int, k: int = 4,
                           seconds: float = 1.0, rounds: int = 4,
                           actor_skip: tuple[float, ...] | None = None) -> float:
    """Time of k learners' updates one after another over that of one :class:`StackedMATD3`
    update of the k (interleaved in ``rounds`` slices: the same machine load for both)."""
    agents = [MATD3(n, obs_dim, cfg, seed=s, actor_skip=actor_skip) for s in range(k)]
    stack = StackedMATD3([MATD3(n, obs_dim, cfg, seed=s, actor_skip=actor_skip)
                          for s in range(k)])
    gen = torch.Generator().manual_seed(0)
    batches = [_random_batch(gen, cfg.batch_size, n, obs_dim, cfg.device) for _ in range(k)]

    def alone() -> None:
        for agent, batch in zip(agents, batches, strict=True):
            agent.update(batch)

    counts, times = {"alone": 0, "stacked": 0}, {"alone": 0.0, "stacked": 0.0}
    fns = {"alone": alone, "stacked": lambda: stack.update(batches)}
    for fn in fns.values():  # warm-up
        fn()
    for _ in range(rounds):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds / rounds:
                fn()
                counts[name] += 1
            times[name] += time.perf_counter() - t0
    return (counts["stacked"] / times["stacked"]) / (counts["alone"] / times["alone"])


def bench_train(episodes: int = 200, quick: bool = False) -> dict[str, Any]:
    """Seconds per 100 training episodes of the shipped 3v3 DAO-MATD3 config (from scratch,
    ``episodes`` episodes, evaluation left out), update rates batched vs per-agent loop,
    update rates for 1 and 2 torch threads and several batch sizes, and the speed-up of 4
    seeds side by side (:func:`seed_batch_speedup`, 300 episodes; 120 with ``quick``)."""
    task, cfg = load_config(SHIPPED_CONFIG)
    n, d = task.n_pursuers, task.obs_dim
    out: dict[str, Any] = {"threads": cfg.threads, "batch_size": cfg.batch_size,
                           "hidden": list(cfg.hidden), "num_envs": cfg.num_envs,
                           "updates_per_step": cfg.updates_per_step}
    skip = actor_prior_skip(cfg, task)
    with torch_threads(cfg.threads):
        out.update(updates_per_second(cfg, n, d, seconds=1.0 if quick else 3.0, actor_skip=skip))
        for threads in (1, 2):
            torch.set_num_threads(threads)
            for batch in ((256,) if quick else (256, 1024)):
                rate = updates_per_second(cfg.replace(batch_size=batch), n, d, actor_skip=skip,
                                          seconds=0.5 if quick else 1.5, rounds=1)
                out[f"updates_per_s_threads{threads}_batch{batch}"] = rate["updates_per_s_batched"]
        torch.set_num_threads(1)
        for batch in (32, 256):  # the update alone: per-call overhead (32) vs compute (256)
            out[f"stacked_update_speedup_4_batch{batch}"] = stacked_update_speedup(
                cfg.replace(batch_size=batch), n, d, seconds=0.5 if quick else 2.0,
                actor_skip=skip)

    from mamtp.training.run import train

    with tempfile.TemporaryDirectory() as tmp:
        bench_cfg = cfg.replace(episodes=episodes, eval_every=10**9, eval_episodes=1,
                                checkpoint_every=10**9)
        t0 = time.perf_counter()
        summary = train((task, bench_cfg), Path(tmp) / "run", seed=0, progress=False)
        wall = time.perf_counter() - t0
    out["train_s_per_100_episodes_3v3"] = 100.0 * wall / summary["episodes"]
    out["bench_episodes"] = summary["episodes"]
    out["bench_env_steps_per_s"] = summary["env_steps"] / wall
    out["bench_updates"] = summary["updates"]
    # shipped config: warm-up ends near episode 80 (10000 transitions), then updates dominate
    out.update(seed_batch_speedup(4, episodes=120 if quick else 300))
    if SHIPPED_RUN.is_file():
        shipped = json.loads(SHIPPED_RUN.read_text())
        out["shipped_run_s_per_100_episodes"] = shipped.get("s_per_100_episodes")
        out["shipped_run_wall_s"] = shipped.get("wall_s")
    return out


if __name__ == "__main__":
    print(json.dumps(bench_train(), indent=2))
