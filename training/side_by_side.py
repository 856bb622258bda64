"""K training seeds of one config in one process (docs/training.md, "Seeds side by side").

On a CPU a small MATD3 update is mostly per-call overhead, so :func:`train_side_by_side` trains
the K seeds of one sweep cell together: the K x B training environments are one batched
``Pursuit2D`` (its per-environment streams the concatenation of the K learners' own), and the
learners in lockstep (the same update count) are one :class:`mamtp.training.matd3.StackedMATD3` of
K n actors and 2 K n critics, for acting and for the updates. Everything else is per learner,
exactly as :func:`mamtp.training.run.train` keeps it: its run folder, seed, replay buffer, Adam
moments, exploration and sampling streams, DAO leader, schedule and episode count. Each
learner's run is the one ``train(config, out_dir=out_dirs[k], seed=seeds[k])`` gives, bit for
bit (tests/training/test_side_by_side.py).

A learner that reaches its episode total writes its final evaluation, checkpoint,
``policy.pt`` and ``run.json`` and leaves the stack; its environments keep stepping (on zero
actions) until the last learner is done, and their transitions are discarded.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from mamtp.training.config import read_run_config
from mamtp.training.matd3 import StackedMATD3, set_lr_factor
from mamtp.training.run import (
    Config,
    Run,
    RunError,
    _new_run_dir,
    _resume_dir,
    _stop_on_signals,
    close_outputs,
    end_of_step,
    env_seed,
    explore,
    finish,
    open_outputs,
    open_run,
    read_checkpoint,
    record_step,
    save_checkpoint,
    start_envs,
    training_env_fn,
    updates_due,
    warming_up,
    writes_due,
)

from mamtp_mj.evaluation.episodes import evaluate_2d
from mamtp_mj.sim2d.pursuit2d import env_generators


def train_side_by_side(
    config: Config | None,
    out_dirs: Sequence[str | Path],
    seeds: Sequence[int] | None = None,
    episodes: int | None = None,
    progress: bool = False,
    tensorboard: bool = False,
    resume: bool = False,
    evaluate_fn: Callable[..., dict] | None = None,
) -> list[dict[str, Any]]:
    """Train seed ``seeds[k]`` into the run folder ``out_dirs[k]`` for every k, in one process;
    each folder ends as ``train(config, out_dir=out_dirs[k], seed=seeds[k], episodes=episodes)``
    would leave it. Returns the K run summaries (``run.json``), in order.

    ``resume``: continue the runs in ``out_dirs`` (``seeds`` ignored; ``config`` as for
    ``train(..., resume=...)``); their checkpoints must be at one episode and their configs
    equal, else a one-line :class:`RunError` (resume each alone: ``train(None, resume=dir)``).
    SIGINT / SIGTERM: a checkpoint of every unfinished learner, then ``KeyboardInterrupt``.
    """
    evaluate_fn = evaluate_fn or evaluate_2d
    with _stop_on_signals() as stop:
        runs = _open_runs(config, out_dirs, seeds, episodes, resume)
        k_runs, b = len(runs), runs[0].cfg.num_envs
        gens = [g for run in runs for g in env_generators(env_seed(run), b)]
        env = training_env_fn(runs[0].cfg)(runs[0].task, k_runs * b, gens)  # type: ignore[arg-type]
        obs = start_envs(runs, env, env.reset())
        stacks = _Stacks(runs)
        active = [k for k in range(k_runs) if runs[k].state.episode < runs[k].cfg.episodes]
        summaries: list[dict[str, Any]] = [{} for _ in runs]
        for k, run in enumerate(runs):
            open_outputs(run, progress, tensorboard)
            if k not in active:  # killed after its last checkpoint, before its run.json
                close_outputs(run)
                summaries[k] = finish(run, progress, evaluate_fn)
        try:
            while active:
                stop.check()
                obs = _collect(runs, active, stacks, env, obs)
                for run in runs:
                    run.obs = obs
                _learn(runs, active, stacks)
                for k in list(active):
                    if writes_due(runs[k]):
                        stacks.sync(k)
                    if end_of_step(runs[k], evaluate_fn):
                        stacks.release(k)
                        active.remove(k)
                        close_outputs(runs[k])
                        summaries[k] = finish(runs[k], progress, evaluate_fn)
        except KeyboardInterrupt:
            if not stop.forced:
                for k in active:
                    stacks.sync(k)
                    save_checkpoint(runs[k])
            raise
        finally:
            for k in active:
                close_outputs(runs[k])
        stop.check()  # a signal in the last step: the runs are complete, and interrupted
        return summaries


def _open_runs(config: Config | None, out_dirs: Sequence[str | Path], seeds: Sequence[int] | None,
               episodes: int | None, resume: bool) -> list[Run]:
    """Every folder checked before any is written, then the K runs opened as ``train`` does."""
    dirs = [Path(d) for d in out_dirs]
    if not dirs:
        raise RunError("side by side: give at least one run folder")
    if len({d.resolve() for d in dirs}) != len(dirs):
        raise RunError(f"side by side: the run folders must differ, got {[str(d) for d in dirs]}")
    if not resume:
        if seeds is None or len(seeds) != len(dirs):
            raise RunError(f"side by side: give one seed per run folder ({len(dirs)} folders, "
                           f"seeds {None if seeds is None else list(seeds)})")
        for d in dirs:
            _new_run_dir(d)
        return [open_run(config, d, int(s), episodes, None, None, None)
                for d, s in zip(dirs, seeds, strict=True)]
    for d in dirs:
        _resume_dir(d)
    checkpoints = [read_checkpoint(d) for d in dirs]
    at = [int(c["episode"]) for c in checkpoints]
    if len(set(at)) > 1:
        raise RunError(f"side-by-side resume needs checkpoints at one episode; the folders hold "
                       f"episodes {at}: resume each alone (train(None, resume=dir))")
    saved = [read_run_config(d / "config.toml") for d in dirs]
    if any(t.to_dict() != saved[0][0].to_dict() or c.to_dict() != saved[0][1].to_dict()
           for t, c in saved):
        raise RunError("side-by-side resume needs runs of one config; the folders' config.toml "
                       "differ: resume each alone (train(None, resume=dir))")
    return [open_run(config, None, 0, episodes, d, None, None, checkpoint=c)
            for d, c in zip(dirs, checkpoints, strict=True)]


class _Stacks:
    """Which learners are stacked together (:class:`StackedMATD3`). A learner in no stack has a
    current :class:`MATD3` of its own; a stacked one's is brought up to date by :meth:`sync`."""

    def __init__(self, runs: list[Run]) -> None:
        self.runs = runs
        self.of: dict[int, tuple[StackedMATD3, list[int]]] = {}  # learner -> (stack, members)

    def updates(self, k: int) -> int:
        return self.of[k][0].updates if k in self.of else self.runs[k].state.agent.updates

    def sync(self, k: int) -> None:
        if k in self.of:
            stack, members = self.of[k]
            stack.sync(members.index(k))

    def release(self, k: int) -> None:
        """Dissolve learner k's stack (every member's MATD3 made current)."""
        if k in self.of:
            stack, members = self.of[k]
            for j, m in enumerate(members):
                stack.sync(j)
                del self.of[m]

    def stack(self, members: list[int]) -> StackedMATD3:
        """The stack of exactly these learners (made, and theirs dissolved, when needed)."""
        if members[0] in self.of and self.of[members[0]][1] == members:
            return self.of[members[0]][0]
        for m in members:
            self.release(m)
        stack = StackedMATD3([self.runs[m].state.agent for m in members])
        for m in members:
            self.of[m] = (stack, members)
        return stack


def _collect(runs: list[Run], active: list[int], stacks: _Stacks, env: Any, obs: np.ndarray
             ) -> np.ndarray:
    """One step of all K x B environments: ``collect`` of every active learner on its slice
    (a finished learner's environments step on zero actions; their transitions are dropped)."""
    k_runs, b = len(runs), runs[0].cfg.num_envs
    obs_k = obs.reshape(k_runs, b, *obs.shape[1:])
    means = _mean_actions(runs, [k for k in active if not warming_up(runs[k])], stacks, obs_k)
    act = np.zeros((k_runs, b, obs.shape[1]), dtype=np.float32)
    for k in active:
        act[k] = explore(runs[k], obs_k[k], means.get(k))
    next_obs, rew, terminated, truncated, info = env.step(act.reshape(k_runs * b, -1))
    for k in active:
        sl = slice(k * b, (k + 1) * b)
        part = {key: (v[sl] if isinstance(v, np.ndarray) and len(v) == k_runs * b else v)
                for key, v in info.items()}
        record_step(runs[k], obs_k[k], act[k], next_obs[sl], rew[sl], terminated[sl],
                    truncated[sl], part)
    return next_obs


def _mean_actions(runs: list[Run], acting: list[int], stacks: _Stacks, obs_k: np.ndarray
                  ) -> dict[int, np.ndarray]:
    """The deterministic actions of the learners ``acting``: one call per stack."""
    out: dict[int, np.ndarray] = {}
    by_stack: dict[int, list[int]] = {}
    for k in acting:
        if k in stacks.of:
            by_stack.setdefault(id(stacks.of[k][0]), []).append(k)
        else:
            st = runs[k].state
            out[k] = st.agent.act(obs_k[k], 0.0, None, st.leader)
    for ks in by_stack.values():
        stack, members = stacks.of[ks[0]]
        res = stack.act_mean(torch.as_tensor(obs_k[ks], device=stack.device),
                             [members.index(k) for k in ks], [runs[k].state.leader for k in ks])
        for k, a in zip(ks, res, strict=True):
            out[k] = a.cpu().numpy()
    return out


def _learn(runs: list[Run], active: list[int], stacks: _Stacks) -> None:
    """``learn`` of every active learner: those in lockstep (same update count, same updates
    owed, same learning rates) in one stack, a learner alone on its own :class:`MATD3`."""
    groups: dict[tuple[int, int, float], list[int]] = {}
    for k in active:
        due = updates_due(runs[k])
        if due:
            factor = runs[k].cfg.lr_factor(runs[k].state.episode)
            groups.setdefault((stacks.updates(k), due, factor), []).append(k)
    bsz = runs[0].cfg.batch_size
    for (_, due, factor), members in groups.items():
        if len(members) == 1:
            stacks.release(members[0])
            st, gen = runs[members[0]].state, runs[members[0]].sample_gen
            set_lr_factor(st.agent, factor)
            for _ in range(due):
                st.agent.update(st.buffer.sample(bsz, gen))
            continue
        stack = stacks.stack(members)
        set_lr_factor(stack, factor)
        for _ in range(due):
            stack.update([runs[k].state.buffer.sample(bsz, runs[k].sample_gen) for k in members])
