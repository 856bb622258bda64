"""PPO with one policy shared by every pursuer, through SuperSuit and Stable-Baselines3.

The standard parameter-sharing recipe: the PettingZoo environment (``mamtp_mj.parallel_env``)
becomes a vector environment with one entry per pursuer (``supersuit.pettingzoo_env_to_vec_env_v1``),
``--envs`` copies of it are stacked (``supersuit.concat_vec_envs_v1``), and Stable-Baselines3's PPO
trains one policy on every pursuer's experience. The trained policy is then evaluated with the
project's own evaluation (``mamtp_mj.evaluation.episodes.evaluate_2d``) and its JSON summary printed.

Two details of the SuperSuit / SB3 bridge are handled by ``SharedPursuerVecEnv``
(``training/ppo.py``, the PPO learner of ``mamtp sweep`` and ``mamtp experiment``):

* SuperSuit's SB3 adapter folds terminations and truncations into one ``done`` and does not set
  ``info["TimeLimit.truncated"]``, the key PPO reads to bootstrap a timeout from
  ``info["terminal_observation"]`` (which SuperSuit does set): without it the 500-step timeout
  would be learnt as a terminal state of value 0. The wrapper sets it on truncated, not
  terminated, steps.
* SuperSuit's vector environment has no ``seed()``, which ``PPO(seed=...)`` calls: the wrapper
  keeps the seed for the next reset, where copy ``k`` is reset with ``seed + k``.

Run: ``python examples/sb3_ppo.py --timesteps 200000 --seed 0`` (needs ``pip install -e ".[sb3]"``;
without it the example prints that hint in one line and exits with code 2).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from mamtp.training.ppo import make_vec_env, sb3_missing, shared_policy


def make_task(relative_speed: float = 1.0, task_file: str | None = None):
    """The paper's task: 3v3, repulsive evaders, ``relative_speed``, observation without rates."""
    from mamtp_mj.task import load_task

    return load_task(task_file, [f"relative_speed={relative_speed}", "observe_rates=false"])


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=200_000,
                   help="PPO training timesteps, counted per pursuer (default 200000)")
    p.add_argument("--wall-s", type=float, default=None,
                   help="stop training after this many seconds of wall time, or at --timesteps, "
                   "whichever comes first (default: no wall-time limit)")
    p.add_argument("--seed", type=int, default=0, help="training seed (default 0)")
    p.add_argument("--envs", type=int, default=4, help="environment copies stepped together (default 4)")
    p.add_argument("--eval-episodes", type=int, default=500, help="evaluation episodes (default 500)")
    p.add_argument("--eval-seed", type=int, default=0, help="evaluation seed (default 0)")
    p.add_argument("--relative-speed", type=float, default=1.0,
                   help="evader speed over pursuer speed (default 1.0)")
    p.add_argument("--task", default=None, help="a task TOML file instead of the default 3v3 task")
    p.add_argument("--n-steps", type=int, default=2048,
                   help="PPO rollout steps per vector entry (SB3's default 2048)")
    p.add_argument("--batch-size", type=int, default=64, help="PPO minibatch size (SB3's default 64)")
    p.add_argument("--gamma", type=float, default=0.99,
                   help="PPO's discount (SB3's default 0.99; the paper's MATD3 uses 0.95)")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1)")
    p.add_argument("--out", default=None, help="directory to save the SB3 model (ppo_shared.zip) "
                   "and the summary (summary.json) in")
    p.add_argument("--verbose", type=int, default=0, help="SB3 verbosity (0, 1)")
    args = p.parse_args(argv)
    if args.wall_s is not None and not args.wall_s > 0:
        p.error(f"--wall-s {args.wall_s}: must be a positive number of seconds")
    if not 0.0 <= args.gamma < 1.0:
        p.error(f"--gamma {args.gamma}: must be in [0, 1)")
    return args


def wall_time_limit(seconds: float | None):
    """An SB3 callback that ends ``learn`` once ``seconds`` of wall time have passed (None: never)."""
    from stable_baselines3.common.callbacks import BaseCallback

    class WallTimeLimit(BaseCallback):
        def _on_training_start(self) -> None:
            self.deadline = time.perf_counter() + seconds if seconds is not None else None

        def _on_step(self) -> bool:
            return self.deadline is None or time.perf_counter() < self.deadline

    return WallTimeLimit()


def main(argv: Sequence[str] | None = None) -> dict[str, Any]:
    """Train, evaluate and print the summary (with ``train_wall_s`` and more); returns it.
    Without the extra ``sb3``: the install hint in one line, exit code 2."""
    args = parse_args(argv)
    missing = sb3_missing()
    if missing:
        print(f"sb3_ppo.py: error: {missing}", file=sys.stderr)
        raise SystemExit(2)
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecMonitor

    from mamtp_mj.evaluation.episodes import evaluate_2d, nan_to_none

    torch.set_num_threads(args.threads)
    task = make_task(args.relative_speed, args.task)
    vec = VecMonitor(make_vec_env(task, args.envs))
    model = PPO("MlpPolicy", vec, n_steps=args.n_steps, batch_size=args.batch_size, seed=args.seed,
                gamma=args.gamma, device="cpu", verbose=args.verbose)
    start = time.perf_counter()
    model.learn(total_timesteps=args.timesteps, callback=wall_time_limit(args.wall_s))
    train_wall = time.perf_counter() - start
    vec.close()
    start = time.perf_counter()
    summary = evaluate_2d(task, shared_policy(model, task), args.eval_episodes, seed=args.eval_seed)
    eval_wall = time.perf_counter() - start
    summary = nan_to_none({
        **summary,
        "timesteps": int(model.num_timesteps),
        "train_wall_s": round(train_wall, 1),
        "eval_wall_s": round(eval_wall, 1),
        "wall_limit_s": args.wall_s,
        "seed": args.seed, "envs": args.envs, "eval_seed": args.eval_seed, "gamma": args.gamma,
        "relative_speed": task.relative_speed,
    })
    if args.out is not None:
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        model.save(out / "ppo_shared.zip")
        (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    print(json.dumps(summary, indent=2))
    print(f"wall time: train {train_wall:.1f} s, evaluation {eval_wall:.1f} s", file=sys.stderr)
    return summary


if __name__ == "__main__":
    main()
