"""A training run, read top to bottom like a CleanRL script: :func:`train` opens the run
folder, then loops collect -> learn -> evaluate -> checkpoint until the episode count is
reached; each step is one function of a :class:`Run` (the run's state, no hidden globals).

Run folder: ``config.toml`` (resolved [task] and [train]), ``run.json`` (seed, wall time,
counters, best and final evaluation), ``metrics.csv`` (one row per evaluation),
``checkpoint.pt`` + ``replay.pt`` (the full state, for ``--resume``; the pair before it as
``checkpoint.prev.pt`` + ``replay.prev.pt``), ``policy.pt`` (actors +
leader, for ``mamtp eval``), ``policy_best.pt`` (the best evaluation's),
``snapshots/policy_epNNNNNN.pt`` (every evaluated policy), ``returns.png`` and ``steps.png``.
The checkpoint format is :mod:`mamtp.training.checkpoint`'s. SIGINT (Ctrl-C) or SIGTERM while
training writes a checkpoint at the end of the current step and raises ``KeyboardInterrupt``:
``--resume`` continues from there. A resume is exact: the checkpoint holds every stream and
the training environments' state (:func:`resume_state`), so a run killed at any moment and
resumed ends bit for bit as the run never interrupted (older checkpoints, without that state,
resume with their streams re-seeded from (seed, episode), as before: said once on stderr).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from mamtp.training.checkpoint import (
    CheckpointError,
    TrainState,
    adopt_pair,
    averaged_policy,
    from_saved,
    has_checkpoint,
    policy_payload,
    read_policy,
    read_training,
    restore_training,
    rng_from_state,
    rng_state,
    save_atomic,
    save_training,
    snapshots,
    to_saved,
)
from mamtp.training.config import (
    Algo,
    DaoLeaderPick,
    FinalLeader,
    FinalLeaderBy,
    TrainConfig,
    config_to_toml,
    load_config,
    read_run_config,
    read_tables,
)
from mamtp.training.environment import training_env_fn
from mamtp.training.evaluate import actor_policy
from mamtp.training.matd3 import MATD3, actor_prior_skip, add_noise, pick_leader, set_lr_factor
from mamtp.training.plots import plot_curves
from mamtp.training.priors import actor_prior
from mamtp.training.replay import ReplayBuffer

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.files import OutputError, check_output_dir, write_text_atomic
from mamtp_mj.rules.events import Outcome
from mamtp_mj.task import Obs, TaskConfig, task_from_dict

Config = str | Path | dict | tuple[TaskConfig, TrainConfig]
RESUMABLE = ("episodes", "device")  # train fields a resume may change


class RunError(ValueError):
    """A bad run folder or run argument (one-line message)."""


def _seed_int(*parts: int) -> int:
    return int(np.random.SeedSequence([int(p) for p in parts]).generate_state(1)[0])


def metrics_columns(n: int) -> list[str]:
    """Header of ``metrics.csv`` for n pursuers."""
    return [
        "episode", "env_steps", "updates", "wall_s", "success_rate", "mean_steps_success",
        "collision_rate", "timeout_rate",
        *[f"return_p{i}" for i in range(n)],  # evaluation mean return per pursuer
        "train_success_rate", "train_mean_steps",
        *[f"train_return_p{i}" for i in range(n)],  # mean over the last eval_every episodes
        "leader",  # the leading actor in DAO (-1: every pursuer its own actor)
    ]


def evaluation_score(res: dict[str, Any], max_steps: int) -> float:
    """Model-selection score of an evaluation (``policy_best.pt``): success rate minus half the
    mean steps of successes over ``max_steps`` (at 500 steps, 0.01 of success = 10 steps)."""
    steps = res["mean_steps_success"]
    steps = max_steps if steps is None else steps
    return float(res["success_rate"]) - 0.5 * steps / max_steps


def shaped_reward(rew: np.ndarray, act: np.ndarray, obs: np.ndarray, turn_penalty: float
                  ) -> np.ndarray:
    """Training-only shaping: ``rew - turn_penalty * (a_t - a_{t-1})^2`` per pursuer, with a_t the
    clipped action and a_{t-1} the last one, entry 2 of the observation (omega / w_max)."""
    return rew - turn_penalty * (np.clip(act, -1.0, 1.0) - obs[..., Obs.TURN]) ** 2


def store_transitions(
    buffer: ReplayBuffer,
    obs: np.ndarray,
    act: np.ndarray,
    rew: np.ndarray,
    terminated: np.ndarray,
    info: dict[str, Any],
) -> None:
    """Store one vector step: next_obs is ``info["final_obs"]`` (the ended episode's last
    observation where an env was auto-reset), and only termination (success, collision) masks
    the bootstrap; a truncated (timeout) transition is stored unmasked: it bootstraps."""
    buffer.add(obs, act, rew, info["final_obs"], terminated)


# ---- the run's state ----
@dataclass
class Run:
    """A training run in progress: its folder and configs, the checkpointed state, the random
    streams and schedule of this process, and the evaluations seen."""

    run_dir: Path
    task: TaskConfig
    cfg: TrainConfig
    seed: int
    state: TrainState
    rng: np.random.Generator  # exploration (warm-up actions, action noise)
    sample_gen: torch.Generator  # replay sampling
    next_eval: int  # episode of the next evaluation
    next_ckpt: int  # episode of the next checkpoint
    t_start: float  # time.perf_counter() when this process started training
    credit: float = 0.0  # gradient steps owed (updates_per_step per transition)
    pick_due: bool = False  # DAO, dao_leader_pick = "evaluated": a leader pick is owed
    final_eval: dict[str, Any] | None = None  # the last evaluation's metrics row
    best_eval: dict[str, Any] | None = None  # the best-scoring one (policy_best.pt)
    env: Any = None  # the training environments (shared by the seeds side by side)
    env_rows: slice = field(default_factory=lambda: slice(None))  # this run's rows of env
    obs: np.ndarray | None = None  # env's current observation (all rows)
    saved_env: dict[str, Any] | None = None  # a resumed checkpoint's environments, until loaded
    bar: Any = None  # the tqdm progress bar, or None
    tensorboard: Any = None  # a torch.utils.tensorboard SummaryWriter (run_dir/tensorboard), or None

    @property
    def metrics_path(self) -> Path:
        return self.run_dir / "metrics.csv"

    def wall(self) -> float:
        """Seconds of training in this run, earlier processes included."""
        return self.state.wall_before + time.perf_counter() - self.t_start


# ---- the loop ----
def train(
    config: Config | None,
    out_dir: str | Path | None = None,
    seed: int = 0,
    episodes: int | None = None,
    resume: str | Path | None = None,
    progress: bool = True,
    device: str | None = None,
    env_fn: Callable[[TaskConfig, int, int], Any] | None = None,
    evaluate_fn: Callable[..., dict] | None = None,
    task_overrides: Mapping[str, Any] | None = None,
    tensorboard: bool = False,
) -> dict[str, Any]:
    """Train MATD3 / DAO-MATD3 into the run folder ``out_dir`` (or continue ``resume``).

    ``episodes`` overrides the config's total (exactly that many training episodes) and
    ``device`` its torch device ("cpu", "cuda"; results agree across devices up to
    floating-point noise); ``task_overrides`` (task field -> value, the CLI's ``--set``) apply
    on top of the config's ``[task]`` table. With ``resume``, a ``config`` or ``task_overrides``
    given must match the run's ``config.toml`` (``episodes`` and ``device`` may change).
    Returns the run summary (``run.json``). ``env_fn(task, num_envs, seed)`` and
    ``evaluate_fn`` replace the 2D model and ``evaluate_2d`` (tests). SIGINT / SIGTERM: a
    checkpoint, then ``KeyboardInterrupt``. ``tensorboard``: every evaluation's metrics also
    go to TensorBoard, in ``run_dir/tensorboard`` (``tensorboard --logdir DIR``).
    """
    evaluate_fn = evaluate_fn or evaluate_2d
    with _stop_on_signals() as stop:
        run = open_run(config, out_dir, seed, episodes, resume, device, task_overrides)
        env = (env_fn or training_env_fn(run.cfg))(run.task, run.cfg.num_envs, env_seed(run))
        obs = start_envs([run], env, env.reset())
        open_outputs(run, progress, tensorboard)
        try:
            while run.state.episode < run.cfg.episodes:
                stop.check()
                obs = run.obs = collect(run, env, obs)
                learn(run)
                end_of_step(run, evaluate_fn)
        except KeyboardInterrupt:
            if not stop.forced:
                save_checkpoint(run)
            raise
        finally:
            close_outputs(run)
        summary = finish(run, progress, evaluate_fn)
        stop.check()  # a signal in the last step: the run is complete, and interrupted
        return summary


def start_envs(runs: list[Run], env: Any, obs: np.ndarray) -> np.ndarray:
    """Run k's rows of the just-reset ``env`` (``obs``: its first observation) are
    ``slice(k B, (k + 1) B)``; a resumed run's saved environments and observation replace its
    rows. Returns the observation (all rows)."""
    b = runs[0].cfg.num_envs
    obs = np.array(obs)
    for k, run in enumerate(runs):
        run.env, run.env_rows = env, slice(k * b, (k + 1) * b)
        if run.saved_env is not None:
            env.load_state_dict(from_saved(run.saved_env["env"]), run.env_rows)
            obs[run.env_rows] = run.saved_env["obs"].numpy()
            run.saved_env = None
    for run in runs:
        run.obs = obs
    return obs


def env_seed(run: Run) -> int:
    """Seed of the training environments of a run (re-drawn from its episode on a resume)."""
    return _seed_int(run.seed, 4, run.state.episode)


def collect(run: Run, env: Any, obs: np.ndarray) -> np.ndarray:
    """One step of every training environment: random actions during warm-up, then the noisy
    actors (DAO: the leader for everyone); the transitions go to the replay buffer, finished
    episodes to the recent-episode records (never past the run's total), and DAO picks a new
    leader every ``dao_epsilon`` episodes once the buffer is full. Returns the next obs."""
    act = explore(run, obs)
    return record_step(run, obs, act, *env.step(act))


def warming_up(run: Run) -> bool:
    """Whether the run still collects with uniform random actions (``warmup_steps``)."""
    return run.state.buffer.added < run.cfg.warmup_steps


def explore(run: Run, obs: np.ndarray, mean: np.ndarray | None = None) -> np.ndarray:
    """Exploring actions [B, n] for obs: uniform during warm-up, then the actors' (DAO: the
    leader's) with Gaussian noise decaying over ``expl_decay_episodes``. ``mean``: the actors'
    deterministic actions for obs, when computed already (the side-by-side trainer)."""
    st, cfg = run.state, run.cfg
    if warming_up(run):
        return run.rng.uniform(-1.0, 1.0, (cfg.num_envs, run.task.n_pursuers)).astype(np.float32)
    frac = min(1.0, st.episode / cfg.expl_decay_episodes)
    std = cfg.expl_noise + frac * (cfg.expl_noise_final - cfg.expl_noise)
    if mean is None:
        return st.agent.act(obs, std, run.rng, st.leader)
    return add_noise(mean, std, run.rng)


def record_step(run: Run, obs: np.ndarray, act: np.ndarray, next_obs: np.ndarray,
                rew: np.ndarray, terminated: np.ndarray, truncated: np.ndarray,
                info: dict[str, Any]) -> np.ndarray:
    """The bookkeeping of one environment step (``env.step``'s results): shaping, replay,
    finished episodes, DAO's leader pick (see :func:`collect`). Returns next_obs."""
    st, cfg, n = run.state, run.cfg, run.task.n_pursuers
    if cfg.turn_penalty:
        rew = shaped_reward(rew, act, obs, cfg.turn_penalty)
    store_transitions(st.buffer, obs, act, rew, terminated, info)
    st.env_steps += cfg.num_envs
    for b in np.flatnonzero(terminated | truncated):
        if st.episode >= cfg.episodes:  # episodes ending beyond the total are not counted
            break
        st.recent_returns.append(np.asarray(info["episode_return"][b], dtype=np.float64))
        st.recent_steps.append(int(info["episode_steps"][b]))
        st.recent_success.append(int(info["outcome"][b]) == Outcome.SUCCESS)
        st.episode += 1
        if run.bar is not None:
            run.bar.update(1)
    # DAO (Algorithm 1): once the buffer is full, a new leader every epsilon episodes
    if cfg.algo == "dao-matd3" and st.buffer.full and st.episode // cfg.dao_epsilon > st.dao_period:
        if cfg.dao_leader_pick == DaoLeaderPick.EVALUATED:
            run.pick_due = True  # made by end_of_step on the updated actors, which counts it
        else:
            st.dao_period = st.episode // cfg.dao_epsilon
            st.leader = pick_leader(np.array(st.recent_returns).reshape(-1, n), cfg.dao_epsilon)
    return next_obs


def updates_due(run: Run) -> int:
    """Gradient steps owed after one collect step: ``updates_per_step`` per collected
    transition, once the buffer holds ``max(batch_size, warmup_steps)`` transitions."""
    st, cfg = run.state, run.cfg
    if st.buffer.size < max(cfg.batch_size, cfg.warmup_steps):
        return 0
    run.credit += cfg.num_envs * cfg.updates_per_step
    due = 0
    while run.credit >= 1.0:
        due += 1
        run.credit -= 1.0
    return due


def learn(run: Run) -> None:
    """The gradient steps owed (:func:`updates_due`), each on a fresh replay sample."""
    st, cfg = run.state, run.cfg
    set_lr_factor(st.agent, cfg.lr_factor(st.episode))
    for _ in range(updates_due(run)):
        st.agent.update(st.buffer.sample(cfg.batch_size, run.sample_gen))


def writes_due(run: Run) -> bool:
    """Whether :func:`end_of_step` evaluates, picks DAO's leader by evaluation or checkpoints
    now (the side-by-side trainer brings the learner's networks up to date first)."""
    ep = run.state.episode
    return run.pick_due or ep >= run.next_eval or ep >= run.next_ckpt or ep >= run.cfg.episodes


def end_of_step(run: Run, evaluate_fn: Callable[..., dict]) -> bool:
    """After collect and learn: the evaluation and the checkpoint when due (both at the last
    episode), the progress bar. Returns whether the run reached its episode total."""
    done = run.state.episode >= run.cfg.episodes
    if run.pick_due:
        pick_leader_by_evaluation(run, evaluate_fn)
    if run.state.episode >= run.next_eval or done:
        evaluate(run, evaluate_fn)
    _show_progress(run)
    if run.state.episode >= run.next_ckpt or done:
        save_checkpoint(run)
    return done


def pick_leader_by_evaluation(run: Run, evaluate_fn: Callable[..., dict]) -> int:
    """DAO with ``dao_leader_pick = "evaluated"`` (beyond the paper): every actor flies every
    pursuer on ``eval_episodes`` episodes of this pick's own seed (neither ``eval_seed`` nor a
    training seed), and the best (highest success, then fewer mean steps, then the lower
    index) becomes the leader. Returns it."""
    st, cfg = run.state, run.cfg
    st.dao_period = st.episode // cfg.dao_epsilon
    seed = _seed_int(run.seed, 5, st.dao_period)
    leaders = list(range(run.task.n_pursuers))
    best, _ = score_candidates(run.task, st.agent.actor, leaders, cfg.eval_episodes, seed,
                               evaluate_fn)
    st.leader, run.pick_due = leaders[best], False
    return st.leader


def score_candidates(task: TaskConfig, actor: Any, candidates: list[int | None], episodes: int,
                     seed: int, evaluate_fn: Callable[..., dict],
                     by: FinalLeaderBy = FinalLeaderBy.SUCCESS) -> tuple[int, list[float]]:
    """Each candidate policy of ``actor`` (a leader, or None: every pursuer its own actor) on
    ``episodes`` episodes of ``seed``. Returns (the best's position in ``candidates``, each
    candidate's success). The best has the highest success, then the fewest mean steps of
    successes (``by`` "success"), or the highest :func:`evaluation_score` ("score"); ties go
    to the lower position."""
    ranks, successes = [], []
    for k, m in enumerate(candidates):
        res = evaluate_fn(task, actor_policy(actor, m), episodes, seed=seed,
                          num_envs=min(episodes, 100))
        steps = res["mean_steps_success"]
        successes.append(float(res["success_rate"]))
        rank = ((evaluation_score(res, task.max_steps),) if by == FinalLeaderBy.SCORE
                else (successes[-1], -(steps if steps is not None else math.inf)))
        ranks.append((*rank, -k))
    return -max(ranks)[-1], successes


def evaluate(run: Run, evaluate_fn: Callable[..., dict]) -> dict[str, Any]:
    """Evaluate the deterministic policy on ``eval_episodes`` episodes of ``eval_seed``; append
    its row to ``metrics.csv``, keep it as a snapshot (and as ``policy_best.pt`` when it scores
    best so far), redraw the curves. Returns the row."""
    st, cfg, task, n = run.state, run.cfg, run.task, run.task.n_pursuers
    res = evaluate_fn(task, actor_policy(st.agent.actor, st.leader), cfg.eval_episodes,
                      seed=cfg.eval_seed, num_envs=min(cfg.eval_episodes, 100))
    tr = np.array(list(st.recent_returns)[-cfg.eval_every:]).reshape(-1, n)
    ret = res["per_pursuer_return"]
    row = {
        "episode": st.episode, "env_steps": st.env_steps, "updates": st.agent.updates,
        "wall_s": round(run.wall(), 2), "success_rate": res["success_rate"],
        "mean_steps_success": res["mean_steps_success"],
        "collision_rate": res["collision_rate"], "timeout_rate": res["timeout_rate"],
        **{f"return_p{i}": ret[i] for i in range(n)},
        "train_success_rate": float(np.mean(st.recent_success)) if st.recent_success else "",
        "train_mean_steps": float(np.mean(st.recent_steps)) if st.recent_steps else "",
        **{f"train_return_p{i}": (tr[:, i].mean() if len(tr) else "") for i in range(n)},
        "leader": -1 if st.leader is None else st.leader,
    }
    with open(run.metrics_path, "a", newline="") as fh:
        csv.DictWriter(fh, fieldnames=metrics_columns(n)).writerow(
            {k: ("" if v is None else v) for k, v in row.items()})
    if run.tensorboard is not None:
        log_scalars(run.tensorboard, row)
    policy = policy_payload(st.agent, cfg, task, st.leader, st.episode, st.env_steps, run.seed)
    # every evaluated policy is kept (65 KB for 3v3): a run can be screened in MuJoCo
    (run.run_dir / "snapshots").mkdir(exist_ok=True)
    save_atomic(policy, run.run_dir / "snapshots" / f"policy_ep{st.episode:06d}.pt")
    score = evaluation_score(res, task.max_steps)
    if score > st.best_score:
        st.best_score, run.best_eval = score, row
        save_atomic(policy, run.run_dir / "policy_best.pt")
    run.final_eval = row
    run.next_eval = (st.episode // cfg.eval_every + 1) * cfg.eval_every
    plot_curves(run.metrics_path, run.run_dir, title=f"{n}v{task.n_evaders} {cfg.algo}")
    return row


def save_checkpoint(run: Run) -> None:
    """``checkpoint.pt`` + ``replay.pt`` (the previous pair kept as ``*.prev.pt``): everything
    ``--resume`` needs to go on from here exactly (:func:`resume_state`)."""
    run.next_ckpt = (run.state.episode // run.cfg.checkpoint_every + 1) * run.cfg.checkpoint_every
    save_training(run.run_dir, run.state, run.cfg, run.task, run.seed, run.wall(),
                  resume_state(run))


def resume_state(run: Run) -> dict[str, Any]:
    """What an exact resume needs beyond the learner, the replay and the counters: the
    exploration and replay-sampling streams (torch's global one draws nothing in a run), the
    gradient-step credit, DAO's owed pick, the schedule, and this run's training environments
    with their current observation (when the environments can save their state)."""
    out: dict[str, Any] = {
        "rng": rng_state(run.rng), "sample_gen": run.sample_gen.get_state(),
        "credit": float(run.credit),
        "pick_due": bool(run.pick_due), "next_eval": int(run.next_eval),
        "next_ckpt": int(run.next_ckpt),
    }
    if run.obs is not None and hasattr(run.env, "state_dict"):
        out["env"] = to_saved(run.env.state_dict(run.env_rows))
        out["obs"] = torch.from_numpy(np.array(run.obs[run.env_rows]))
    return out


def open_outputs(run: Run, progress: bool, tensorboard: bool) -> None:
    """The run's progress bar and TensorBoard writer, as asked."""
    run.bar = _progress_bar(run) if progress else None
    run.tensorboard = _tensorboard_writer(run.run_dir) if tensorboard else None


def close_outputs(run: Run) -> None:
    if run.bar is not None:
        run.bar.close()
    if run.tensorboard is not None:
        run.tensorboard.close()


def _tensorboard_writer(run_dir: Path) -> Any:
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(run_dir / "tensorboard"))


def log_scalars(writer: Any, row: dict[str, Any]) -> None:
    """Every number of a metrics row as a TensorBoard scalar at its episode."""
    for key, value in row.items():
        if key != "episode" and isinstance(value, (int, float)) and not isinstance(value, bool):
            writer.add_scalar(key, value, global_step=row["episode"])
    writer.flush()


def finish(run: Run, report: bool = False, evaluate_fn: Callable[..., dict] | None = None
           ) -> dict[str, Any]:
    """Write the final ``policy.pt`` (with ``average_last``: the weight average, evaluated on
    the run's evaluation episodes) and ``run.json``; returns the summary (with the best and
    the final evaluation, and ``last_eval``, the last policy's, when averaging); ``report``
    prints them."""
    st, cfg = run.state, run.cfg
    save_atomic(policy_payload(st.agent, cfg, run.task, st.leader, st.episode, st.env_steps,
                               run.seed), run.run_dir / "policy.pt")
    averaged = average_final_policy(run, evaluate_fn or evaluate_2d)
    wall = run.wall()
    summary = {
        "seed": run.seed, "algo": str(cfg.algo), "episodes": st.episode,
        "env_steps": st.env_steps, "updates": st.agent.updates, "wall_s": round(wall, 2),
        "s_per_100_episodes": round(100.0 * wall / max(st.episode, 1), 3),
        "leader": -1 if st.leader is None else st.leader,
        "best_eval": _eval_summary(run.best_eval), "final_eval": _eval_summary(run.final_eval),
        "threads": cfg.threads, "device": cfg.device,
    }
    if averaged is not None:
        summary["last_eval"], summary["final_eval"] = summary["final_eval"], averaged
        summary["leader"] = averaged.pop("leader")  # the final policy's (DAO: maybe picked)
    write_text_atomic(run.run_dir / "run.json", json.dumps(summary, indent=2, default=float))
    if report:
        final = _eval_text(summary["final_eval"])
        if averaged is not None:
            eps = averaged.get("averaged_episodes")
            how = (f"weights of the {len(eps)} policies of episodes {eps[0]} to {eps[-1]} "
                   "averaged; " if eps else "")
            if "leader_success" in averaged:
                how += (f"leader {summary['leader']} picked on evaluation; " if summary["leader"] >= 0
                        else "each pursuer's own actor kept on evaluation; ")
            final += f" ({how}the last alone {_eval_text(summary['last_eval'])})"
        print(f"train: best evaluation {_eval_text(summary['best_eval'])}; final {final}",
              file=sys.stderr)
    return summary


def average_final_policy(run: Run, evaluate_fn: Callable[..., dict]) -> dict[str, Any] | None:
    """With ``average_last`` or ``final_leader = "evaluated"``: ``policy.pt`` becomes what the
    run delivers (:func:`deliver`). Returns its evaluation (the run's evaluation episodes) with
    the episodes averaged and the leaders' evaluations; None with neither option."""
    st, cfg = run.state, run.cfg
    if not cfg.average_last and cfg.final_leader != FinalLeader.EVALUATED:
        return None
    path = run.run_dir / "policy.pt"
    out: dict[str, Any] = {"episode": int(st.episode),
                           **deliver(path, run.run_dir, st.episode, run.task, cfg, evaluate_fn)}
    policy = read_policy(path)
    res = evaluate_fn(run.task, actor_policy(policy.actor, policy.leader), cfg.eval_episodes,
                      seed=cfg.eval_seed, num_envs=min(cfg.eval_episodes, 100))
    out.update(success_rate=float(res["success_rate"]), mean_steps_success=res["mean_steps_success"],
               leader=-1 if policy.leader is None else policy.leader)
    averaged = torch.load(path, weights_only=True).get("averaged_episodes")
    if averaged is not None:
        out["averaged_episodes"] = averaged
    return out


def averaged_snapshots(run_dir: Path, episode: int, average_last: float) -> list[Path]:
    """The snapshots ``average_last`` averages for a run of ``episode`` episodes: those of
    episodes (1 - average_last) x episode to episode, oldest first."""
    since = (1.0 - average_last) * episode
    return [p for e, p in snapshots(run_dir) if since <= e <= episode]


def deliver(path: Path, run_dir: Path, episode: int, task: TaskConfig, cfg: TrainConfig,
            evaluate_fn: Callable[..., dict]) -> dict[str, Any]:
    """Make policy file ``path`` the policy that run ``run_dir`` delivers after ``episode``
    episodes, from its snapshots: with ``average_last`` their weight average
    (:func:`averaged_snapshots`; else ``path`` as it is), with ``final_leader = "evaluated"``
    its leader picked (:func:`pick_final_leader`). Returns the pick's ``leader_success`` (and
    MATD3's ``own_actors_success``); {} without a pick."""
    if cfg.average_last:
        save_atomic(averaged_policy(averaged_snapshots(run_dir, episode, cfg.average_last)), path)
    out: dict[str, Any] = {}
    if cfg.final_leader == FinalLeader.EVALUATED:
        payload = torch.load(path, weights_only=True)
        leader, out["leader_success"], own = pick_final_leader(task, cfg, path, evaluate_fn)
        payload["leader"] = -1 if leader is None else leader
        if own is not None:
            out["own_actors_success"] = own
        save_atomic(payload, path)
    return out


def final_candidates(cfg: TrainConfig, groups: int) -> list[int | None]:
    """What ``final_leader = "evaluated"`` chooses among, in order: for MATD3 every pursuer its
    own actor (None), then each of the ``groups`` actors as every pursuer's leader."""
    return ([] if cfg.algo == Algo.DAO_MATD3 else [None]) + list(range(groups))


def pick_final_leader(task: TaskConfig, cfg: TrainConfig, path: Path,
                      evaluate_fn: Callable[..., dict]
                      ) -> tuple[int | None, list[float], float | None]:
    """The best candidate policy of policy file ``path`` on ``final_leader_episodes`` (0:
    ``eval_episodes``) episodes of the run's evaluation seed: each actor as every pursuer's
    leader and, for MATD3, every pursuer its own actor (leader None; beyond the paper's DAO,
    whose final policy always has a leader), ranked by ``final_leader_by``
    (:func:`score_candidates`; ties to the own actors, then the lower index). Returns (leader,
    each actor's success as leader, the own actors' success or None)."""
    actor = read_policy(path).actor
    episodes = cfg.final_leader_episodes or cfg.eval_episodes
    candidates = final_candidates(cfg, actor.groups)
    best, successes = score_candidates(task, actor, candidates, episodes, cfg.eval_seed,
                                       evaluate_fn, cfg.final_leader_by)
    own = successes[0] if candidates[0] is None else None
    leaders = [sc for sc, m in zip(successes, candidates, strict=True) if m is not None]
    return candidates[best], leaders, own


# ---- opening a run: folder, config, state ----
def open_run(config: Config | None, out_dir: str | Path | None, seed: int,
             episodes: int | None, resume: str | Path | None, device: str | None,
             task_overrides: Mapping[str, Any] | None,
             checkpoint: dict[str, Any] | None = None) -> Run:
    """Check the arguments and the folder (nothing is written before every check passed),
    then set up a new run or restore ``resume``'s last checkpoint (``checkpoint``: that
    checkpoint, :func:`read_checkpoint`'s, when read already)."""
    if episodes is not None and (not isinstance(episodes, int) or episodes < 1):
        raise RunError(f"episodes={episodes!r} is not allowed: must be a positive integer")
    if resume is not None:
        run_dir = _resume_dir(resume)
        task, cfg = read_run_config(run_dir / "config.toml")
        if config is not None and _is_file(config, run_dir / "config.toml"):
            config = None  # the run's own config.toml (the CLI passes it)
        if config is not None or task_overrides:
            given = resolve_config(config if config is not None else (task, cfg), task_overrides)
            _check_same_config(run_dir, given, (task, cfg))
    else:
        run_dir = _new_run_dir(out_dir)
        task, cfg = resolve_config(config, task_overrides)
    if episodes is not None:
        cfg = cfg.replace(episodes=episodes)
    if device is not None:
        cfg = cfg.replace(device=device)
        if cfg.device.startswith("cuda") and not torch.cuda.is_available():
            raise RunError(f"--device {device!r}: torch finds no CUDA device on this machine")
    try:
        check_output_dir(run_dir, what="--resume" if resume is not None else "--out")
    except OutputError as exc:
        raise RunError(str(exc)) from None
    if resume is not None:
        checkpoint = checkpoint if checkpoint is not None else read_checkpoint(run_dir)
        seed = int(checkpoint["seed"])
    torch.set_num_threads(cfg.threads)
    n = task.n_pursuers
    state = TrainState(
        agent=MATD3(n, task.obs_dim, cfg, seed=_seed_int(seed, 1),
                    actor_skip=actor_prior_skip(cfg, task),
                    actor_prior=actor_prior(cfg.encircle_prior, task)),
        buffer=ReplayBuffer(cfg.replay_size, n, task.obs_dim, device=cfg.device),
        recent_returns=deque(maxlen=max(cfg.dao_epsilon, cfg.eval_every)),
        recent_steps=deque(maxlen=cfg.eval_every), recent_success=deque(maxlen=cfg.eval_every))
    best_eval = final_eval = None
    if checkpoint is not None:
        restore_training(state, checkpoint)
        _check_continuable(run_dir, cfg.episodes, state.episode)
        best_eval, final_eval = _trim_metrics(run_dir / "metrics.csv", n, state.episode,
                                              task.max_steps)
        for line in (checkpoint.get("notice"), _old_rule_notice(run_dir, checkpoint)):
            if line:
                print(line, file=sys.stderr)
        if "pair" in checkpoint:
            adopt_pair(run_dir, checkpoint["pair"])
    else:
        _write_metrics(run_dir / "metrics.csv", n, [])
    write_text_atomic(run_dir / "config.toml", config_to_toml(task, cfg))
    run = _new_run(run_dir, task, cfg, seed, state)
    run.best_eval, run.final_eval = best_eval, final_eval
    if checkpoint is not None and "resume" in checkpoint:
        restore_streams(run, checkpoint["resume"])
    return run


def _check_continuable(run_dir: Path, total: int, episode: int) -> None:
    """A run at ``episode`` continues to ``total`` episodes; at its total only when killed after
    its last checkpoint, before its ``run.json`` of that episode (it then only finishes)."""
    try:
        finished = json.loads((run_dir / "run.json").read_text()).get("episodes") == episode
    except (OSError, ValueError, AttributeError):  # none, or a damaged one: not finished
        finished = False
    if total < episode or (total == episode and finished):
        raise RunError(f"the run in {str(run_dir)!r} is already at episode {episode}; "
                       f"pass --episodes larger than that to continue it")


def read_checkpoint(run_dir: Path) -> dict[str, Any]:
    """:func:`read_training` of a run folder, its one-line error a :class:`RunError`."""
    try:
        return read_training(run_dir)
    except CheckpointError as exc:
        raise RunError(str(exc)) from None


def _new_run(run_dir: Path, task: TaskConfig, cfg: TrainConfig, seed: int, state: TrainState
             ) -> Run:
    """A run whose streams and schedule are drawn from (seed, episode): a new run's, and an
    old checkpoint's (one without :func:`resume_state`: fresh, reproducible episodes)."""
    episode = state.episode
    return Run(
        run_dir, task, cfg, seed, state,
        rng=np.random.default_rng(_seed_int(seed, 2, episode)),
        sample_gen=torch.Generator().manual_seed(_seed_int(seed, 3, episode)),
        next_eval=(episode // cfg.eval_every + 1) * cfg.eval_every,
        next_ckpt=(episode // cfg.checkpoint_every + 1) * cfg.checkpoint_every,
        t_start=time.perf_counter())


def restore_streams(run: Run, saved: dict[str, Any]) -> None:
    """Put a checkpoint's :func:`resume_state` into a just-opened run (its environments wait
    in ``saved_env`` for :func:`start_envs`)."""
    run.rng = rng_from_state(saved["rng"])
    run.sample_gen = torch.Generator()
    run.sample_gen.set_state(saved["sample_gen"])
    run.credit, run.pick_due = float(saved["credit"]), bool(saved["pick_due"])
    run.next_eval, run.next_ckpt = int(saved["next_eval"]), int(saved["next_ckpt"])
    if "env" in saved:
        run.saved_env = {"env": saved["env"], "obs": saved["obs"]}


def _old_rule_notice(run_dir: Path, checkpoint: dict[str, Any]) -> str | None:
    """The one line saying an old checkpoint resumes with re-seeded streams, or None."""
    saved = checkpoint.get("resume")
    if saved is not None and "env" in saved:
        return None
    what = "its environments" if saved is not None else "its environments and random streams"
    return (f"resume: {run_dir}: the checkpoint (episode {int(checkpoint['episode'])}) predates "
            f"exact resume; {what} are re-seeded from (seed, episode), so the run continues "
            "reproducibly but not as the run never interrupted")


def resolve_config(config: Config | None, task_overrides: Mapping[str, Any] | None = None
                   ) -> tuple[TaskConfig, TrainConfig]:
    """(task, resolved train config) of a training config (TOML path, parsed dict or a
    (task, train) pair) with ``task_overrides`` applied on top of its ``[task]`` table."""
    if config is None:
        raise RunError("give a training config (or --resume DIR)")
    if isinstance(config, tuple):
        task, cfg = config
        if task_overrides:
            task = task_from_dict({**task.to_dict(explicit_only=True), **task_overrides},
                                  source="task overrides")
        return task, cfg.resolved(task)
    if not task_overrides:
        return load_config(config)
    load_config(config)  # the file's own errors first
    raw = config if isinstance(config, dict) else read_tables(config)
    task = task_from_dict({**dict(raw.get("task", {})), **task_overrides},
                          source="task overrides")
    _, cfg = load_config({**raw, "task": task.to_dict(explicit_only=True)})
    return task, cfg


def _check_same_config(run_dir: Path, given: tuple[TaskConfig, TrainConfig],
                       saved: tuple[TaskConfig, TrainConfig]) -> None:
    """A config given with ``--resume`` must be the run's own (but ``episodes``, ``device``)."""
    for table, mine, theirs in (("task", given[0].to_dict(), saved[0].to_dict()),
                                ("train", given[1].to_dict(), saved[1].to_dict())):
        for key, value in mine.items():
            if table == "train" and key in RESUMABLE:
                continue
            if key not in theirs or theirs[key] != value:
                raise RunError(
                    f"--resume {str(run_dir)!r}: the given config differs from the run's "
                    f"config.toml: {table} field {key} = {value!r} given, "
                    f"{theirs.get(key)!r} in the run (leave the config out to resume)")


def _new_run_dir(out_dir: str | Path | None) -> Path:
    if out_dir is None:
        raise RunError("give an output folder (--out DIR) or --resume DIR")
    run_dir = Path(out_dir)
    if run_dir.exists() and not run_dir.is_dir():
        raise RunError(f"--out {str(run_dir)!r} is a file, not a folder; give a new or empty "
                       "folder")
    if run_dir.is_dir() and any(run_dir.iterdir()):
        raise RunError(f"output folder {str(run_dir)!r} already holds files (another run?); "
                       "choose an empty folder or pass --resume")
    return run_dir


def _resume_dir(resume: str | Path) -> Path:
    run_dir = Path(resume)
    if not run_dir.is_dir():
        raise RunError(f"--resume {str(run_dir)!r}: no run there (no such folder)")
    if not (run_dir / "config.toml").is_file():
        raise RunError(f"--resume {str(run_dir)!r}: no run there (config.toml is missing)")
    if not has_checkpoint(run_dir):
        raise RunError(f"--resume {str(run_dir)!r}: checkpoint.pt is missing (config.toml is "
                       "there): the run has no checkpoint to continue from")
    return run_dir


def _trim_metrics(path: Path, n: int, episode: int, max_steps: int
                  ) -> tuple[dict[str, Any] | None, dict[str, Any] | None]:
    """Drop the rows of ``metrics.csv`` written after the checkpoint at ``episode`` (they are
    re-made); returns the best-scoring row kept (as ``evaluate`` picks it) and the last one
    (None for none)."""
    rows: list[dict[str, str]] = []
    if path.is_file():
        with open(path, newline="") as fh:
            rows = [r for r in csv.DictReader(fh) if int(float(r["episode"])) <= episode]
    _write_metrics(path, n, rows)
    best, best_score, last = None, -math.inf, None
    for r in rows:
        steps = float(r["mean_steps_success"]) if r["mean_steps_success"] else None
        res = {"success_rate": float(r["success_rate"]), "mean_steps_success": steps}
        last = {**r, **res, "episode": int(float(r["episode"]))}
        score = evaluation_score(res, max_steps)
        if score > best_score:
            best, best_score = last, score
    return best, last


def _write_metrics(path: Path, n: int, rows: list[dict[str, str]]) -> None:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=metrics_columns(n))
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(path, buf.getvalue())


def _is_file(config: Config, path: Path) -> bool:
    """Whether ``config`` names the file ``path``."""
    if not isinstance(config, (str, Path)) or not Path(config).is_file():
        return False
    return Path(config).resolve() == path.resolve()


# ---- signals, progress ----
class _StopRequest:
    """SIGINT / SIGTERM during training: the first asks the loop to stop at the end of its
    step (a checkpoint is written there); a second one stops at once, without a checkpoint."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self.forced = False

    def handler(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            self.forced = True
            raise KeyboardInterrupt
        self.signum = signum

    def check(self) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt


@contextlib.contextmanager
def _stop_on_signals() -> Iterator[_StopRequest]:
    """Handle SIGINT and SIGTERM with a :class:`_StopRequest` while training (the main thread
    only; a signal ignored before stays ignored); the old handlers come back after."""
    stop = _StopRequest()
    old: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            previous = signal.getsignal(sig)
            if previous is not signal.SIG_IGN:
                old[sig] = previous
                signal.signal(sig, stop.handler)
    try:
        yield stop
    finally:
        for sig, previous in old.items():
            signal.signal(sig, previous)


def _progress_bar(run: Run) -> Any:
    from tqdm import tqdm

    return tqdm(total=run.cfg.episodes, initial=run.state.episode, unit="ep",
                desc=f"train {run.cfg.algo}", dynamic_ncols=True)


def _show_progress(run: Run) -> None:
    """The bar's figures: the last evaluation's, right after it; training ones now and then."""
    st, row = run.state, run.final_eval
    if run.bar is None:
        return
    if row is not None and row["episode"] == st.episode and row["env_steps"] == st.env_steps:
        run.bar.set_postfix(success=f"{row['success_rate']:.2f}",
                            steps=_fmt(row["mean_steps_success"]), leader=row["leader"])
    elif st.recent_success and st.env_steps % (run.cfg.num_envs * 50) == 0:
        run.bar.set_postfix(train_success=f"{np.mean(st.recent_success):.2f}",
                            steps=f"{np.mean(st.recent_steps):.0f}")


def _eval_summary(row: dict[str, Any] | None) -> dict[str, Any] | None:
    if row is None:
        return None
    steps = row["mean_steps_success"]
    return {"episode": int(row["episode"]), "success_rate": float(row["success_rate"]),
            "mean_steps_success": None if steps in (None, "") else float(steps)}


def _eval_text(ev: dict[str, Any] | None) -> str:
    if ev is None:
        return "-"
    return (f"at episode {ev['episode']}: success {ev['success_rate']:.2f}, mean steps "
            f"{_fmt(ev['mean_steps_success'])}")


def _fmt(x: Any) -> str:
    return "-" if x in (None, "") or (isinstance(x, float) and math.isnan(x)) else f"{x:.0f}"
