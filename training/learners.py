"""The learners, behind one small interface: what a sweep, an experiment and ``mamtp eval`` use.

Each learner (:data:`LEARNERS`, keyed by :class:`Learner`) trains run folders (given the task's
and its own settings table as plain dicts, and one seed and folder per run), says whether a run
folder is finished, lists the policy files of a run folder (role ``final``, and ``best`` where
the learner keeps one), its snapshots, and loads a policy for evaluation as the callable the
evaluators take (``obs [B, n, obs_dim] -> actions [B, n]``).

* ``matd3``: the project's trainer (``mamtp.training.run``), MATD3 or DAO-MATD3 (``train.algo``; one
  entry: the same run folder either way). Several seeds train side by side in one process.
* ``ppo``: Stable-Baselines3 PPO shared by the pursuers (``mamtp.training.ppo``; the optional extra
  ``sb3``, needed to train or load, not to import this module).

An unknown learner name is refused here, in one line (:func:`learner`).
"""

from __future__ import annotations

import json
import shutil
from abc import ABC, abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from mamtp_mj.task import TaskConfig, task_from_dict

Policy = Callable[[np.ndarray], np.ndarray]
SUMMARY_FILE = "run.json"  # every learner's run summary


class Learner(StrEnum):
    """What trains a run folder."""

    MATD3 = "matd3"  # the project's trainer: MATD3 or DAO-MATD3 (train.algo)
    PPO = "ppo"  # Stable-Baselines3 PPO shared by the pursuers ([ppo], mamtp.training.ppo)


class LearnerError(ValueError):
    """An unknown learner name (one line)."""


@dataclass(frozen=True)
class Run:
    """One run to train: its seed and its folder."""

    seed: int
    run_dir: Path


def fresh_folder(run_dir: Path) -> None:
    """Empty ``run_dir`` (a run interrupted before its first checkpoint keeps nothing worth
    resuming) and create its parent."""
    if run_dir.exists():
        shutil.rmtree(run_dir)
    run_dir.parent.mkdir(parents=True, exist_ok=True)


class LearnerEntry(ABC):
    """The interface every learner implements; the shared parts."""

    name: ClassVar[Learner]
    table: ClassVar[str]  # its settings table in a sweep ("train", "ppo")
    policies: ClassVar[Mapping[str, str]]  # role ("final", "best") -> file in a run folder
    run_files: ClassVar[tuple[str, ...]]  # the small files of a run folder

    def missing(self) -> str | None:
        """None when the learner can run here, else a one-line message (an install hint)."""
        return None

    @abstractmethod
    def train(self, task: Mapping[str, Any], settings: Mapping[str, Any], runs: Sequence[Run],
              side_by_side: bool = True, progress: bool = False,
              tensorboard: bool = False) -> list[dict[str, Any]]:
        """Train (or finish training) every run; their run summaries, in order."""
        raise NotImplementedError

    @abstractmethod
    def complete(self, summary: Mapping[str, Any], settings: Mapping[str, Any]) -> bool:
        """Whether a run summary says the training ``settings`` asked for is done."""
        raise NotImplementedError

    def finished(self, run_dir: str | Path, settings: Mapping[str, Any]) -> dict[str, Any] | None:
        """The run summary (``run.json``) of a finished run folder (complete, with its final
        policy), else None."""
        run_dir = Path(run_dir)
        path = run_dir / SUMMARY_FILE
        if not path.is_file():
            return None
        summary = json.loads(path.read_text())
        done = self.complete(summary, settings) and (run_dir / self.policies["final"]).is_file()
        return summary if done else None

    def policy_files(self, run_dir: str | Path) -> dict[str, Path]:
        """The policy files a run folder holds: role -> path (``final`` first)."""
        run_dir = Path(run_dir)
        return {role: run_dir / name for role, name in self.policies.items()
                if (run_dir / name).is_file()}

    def snapshots(self, run_dir: str | Path) -> list[tuple[int, Path]]:
        """(episode, file) of the policies saved during training, in order."""
        return []

    @abstractmethod
    def recognizes(self, path: str | Path) -> bool:
        """Whether ``path`` (a policy file or a run folder) is in this learner's format."""
        raise NotImplementedError

    @abstractmethod
    def trained_task(self, path: str | Path) -> dict[str, Any]:
        """The task table a policy file or run folder was trained on ({} if it keeps none)."""
        raise NotImplementedError

    @abstractmethod
    def load_policy(self, path: str | Path, task: TaskConfig) -> Policy:
        """The deterministic policy of a policy file or run folder, for ``task`` (one-line
        ``ValueError`` for a missing, damaged or foreign file, or a task it does not fit)."""
        raise NotImplementedError


class MATD3Learner(LearnerEntry):
    """The project's trainer (``mamtp.training.run``; side by side: ``mamtp.training.side_by_side``)."""

    name = Learner.MATD3
    table = "train"
    policies = {"final": "policy.pt", "best": "policy_best.pt"}
    run_files = ("config.toml", "metrics.csv", SUMMARY_FILE, "policy.pt", "policy_best.pt",
                 "returns.png", "steps.png")

    def train(self, task: Mapping[str, Any], settings: Mapping[str, Any], runs: Sequence[Run],
              side_by_side: bool = True, progress: bool = False,
              tensorboard: bool = False) -> list[dict[str, Any]]:
        """Side by side in this process (``side_by_side``, and more than one run) when none has
        started or all stopped at one checkpoint; else each alone (a fresh start, or a resume
        from its own ``checkpoint.pt``)."""
        from mamtp.training.checkpoint import has_checkpoint
        from mamtp.training.run import RunError
        from mamtp.training.side_by_side import train_side_by_side

        started = [has_checkpoint(r.run_dir) for r in runs]
        if len(runs) < 2 or not side_by_side or any(started) != all(started):
            return [self._alone(task, settings, r, progress, tensorboard) for r in runs]
        dirs = [r.run_dir for r in runs]
        if all(started):
            try:
                return train_side_by_side(None, dirs, resume=True, progress=progress,
                                          tensorboard=tensorboard)
            except RunError:  # checkpoints at different episodes: each resumes alone
                return [self._alone(task, settings, r, progress, tensorboard) for r in runs]
        for run_dir in dirs:
            fresh_folder(run_dir)
        return train_side_by_side(self._config(task, settings), dirs, [r.seed for r in runs],
                                  progress=progress, tensorboard=tensorboard)

    def _alone(self, task: Mapping[str, Any], settings: Mapping[str, Any], run: Run,
               progress: bool, tensorboard: bool) -> dict[str, Any]:
        from mamtp.training import run as trainer  # looked up at the call (tests stand in for train)
        from mamtp.training.checkpoint import has_checkpoint

        if has_checkpoint(run.run_dir) and (run.run_dir / "config.toml").is_file():
            return trainer.train(None, resume=run.run_dir, progress=progress,
                                 tensorboard=tensorboard)
        fresh_folder(run.run_dir)
        return trainer.train(self._config(task, settings), out_dir=run.run_dir, seed=run.seed,
                             progress=progress, tensorboard=tensorboard)

    @staticmethod
    def _config(task: Mapping[str, Any], settings: Mapping[str, Any]) -> Any:
        from mamtp.training.config import load_config

        return load_config({"task": dict(task), "train": dict(settings)})

    def complete(self, summary: Mapping[str, Any], settings: Mapping[str, Any]) -> bool:
        return summary.get("episodes") == settings["episodes"]

    def snapshots(self, run_dir: str | Path) -> list[tuple[int, Path]]:
        from mamtp.training.checkpoint import snapshots

        return snapshots(run_dir)

    def recognizes(self, path: str | Path) -> bool:
        """Any path: its checked loader refuses, in one line, whatever is not its format."""
        return True

    def trained_task(self, path: str | Path) -> dict[str, Any]:
        from mamtp.training.evaluate import checkpoint_info

        return dict(checkpoint_info(path).get("task", {}))

    def load_policy(self, path: str | Path, task: TaskConfig) -> Policy:
        from mamtp.training.evaluate import load_policy

        return load_policy(path, task)


class PPOLearner(LearnerEntry):
    """Stable-Baselines3 PPO (``mamtp.training.ppo``). It keeps no checkpoint: an unfinished run
    starts again; runs train one after the other."""

    name = Learner.PPO
    table = "ppo"
    policies = {"final": "ppo_shared.zip"}
    run_files = ("ppo_shared.zip", "ppo.toml", SUMMARY_FILE)

    def missing(self) -> str | None:
        from mamtp.training import ppo

        return ppo.sb3_missing()

    def train(self, task: Mapping[str, Any], settings: Mapping[str, Any], runs: Sequence[Run],
              side_by_side: bool = True, progress: bool = False,
              tensorboard: bool = False) -> list[dict[str, Any]]:
        """Each run from scratch (``side_by_side``, ``progress`` and ``tensorboard`` have no
        PPO counterpart)."""
        from mamtp.training import ppo

        ppo.require_sb3()
        cfg, task_cfg = ppo.PPO_TABLE.from_dict(dict(settings)), task_from_dict(dict(task))
        out = []
        for run in runs:
            fresh_folder(run.run_dir)
            out.append(ppo.train_ppo(task_cfg, cfg, run.seed, run.run_dir))
        return out

    def complete(self, summary: Mapping[str, Any], settings: Mapping[str, Any]) -> bool:
        return (summary.get("timesteps") or 0) >= settings["timesteps"]

    def recognizes(self, path: str | Path) -> bool:
        """An SB3 model file, or a run folder with ``ppo_shared.zip`` and no MATD3 policy."""
        from mamtp.training.checkpoint import is_sb3_model

        path = Path(path)
        if path.is_dir():
            return (path / self.policies["final"]).is_file() and not any(
                (path / name).is_file() for name in ("policy.pt", "checkpoint.pt"))
        return is_sb3_model(path)

    def trained_task(self, path: str | Path) -> dict[str, Any]:
        from mamtp.training.ppo import trained_task

        return trained_task(path)

    def load_policy(self, path: str | Path, task: TaskConfig) -> Policy:
        from mamtp.training.ppo import load_ppo_policy

        return load_ppo_policy(path, task)


LEARNERS: dict[Learner, LearnerEntry] = {Learner.MATD3: MATD3Learner(), Learner.PPO: PPOLearner()}
# the order in which a path's format is tried: MATD3's checked loader last (it takes any path)
FORMAT_ORDER = (Learner.PPO, Learner.MATD3)


def learner(name: str) -> LearnerEntry:
    """The learner called ``name``; one-line :class:`LearnerError` for an unknown one."""
    if not isinstance(name, str) or name not in LEARNERS:
        raise LearnerError(f"learner {name!r} is not one of {', '.join(LEARNERS)}")
    return LEARNERS[Learner(name)]


def learner_of(path: str | Path) -> LearnerEntry:
    """The learner whose policy file or run folder ``path`` is."""
    return next(LEARNERS[name] for name in FORMAT_ORDER if LEARNERS[name].recognizes(path))


def missing_for(names: Sequence[str]) -> str | None:
    """The first one-line message of a learner among ``names`` that cannot run here, else None."""
    return next((m for m in (learner(n).missing() for n in dict.fromkeys(names)) if m), None)
