"""Checkpoint files, written and read here only: their format, atomic saving, checked loading.

Two kinds share one format tag: ``"train"`` (``checkpoint.pt``: every network, optimizer,
counter, random stream and training environment of a run, for an exact ``--resume``, with the
replay buffer beside it in ``replay.pt``; the two carry one token, and the previous pair is
kept as ``checkpoint.prev.pt`` + ``replay.prev.pt``: :func:`save_training`) and
``"policy"`` (``policy.pt``, ``policy_best.pt``, ``snapshots/``: the actors and the leading actor
only, a few KB, for evaluation). Every file holds plain dicts, lists, numbers and tensors and
loads with ``torch.load(weights_only=True)``; a training checkpoint is a policy file plus the
rest of the run's state, so either loads as a policy.
"""

from __future__ import annotations

import json
import math
import os
import pickle
import uuid
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from mamtp.training.networks import StackedMLP, flat_skip, skip_pairs
from mamtp.training.priors import prior_from_file

from mamtp_mj.files import atomic_output

if TYPE_CHECKING:
    from mamtp.training.config import TrainConfig
    from mamtp.training.matd3 import MATD3
    from mamtp.training.replay import ReplayBuffer

    from mamtp_mj.task import TaskConfig

FORMAT = "mamtp-matd3"
VERSION = 1
_ZIP_MAGIC = b"PK\x03\x04"  # torch.save writes a zip archive


class CheckpointError(ValueError):
    """A missing, unreadable, truncated or foreign checkpoint (one-line message)."""


def save_atomic(obj: Any, path: str | Path) -> None:
    """``torch.save`` to a temporary file beside ``path``, which then replaces it (one
    ``os.replace``: a reader never sees a partial checkpoint, even after a crash)."""
    with atomic_output(path) as tmp, open(tmp, "wb") as fh:
        torch.save(obj, fh)
        fh.flush()
        os.fsync(fh.fileno())


def _not_ours(path: Path, reason: str) -> CheckpointError:
    return CheckpointError(f"{str(path)!r} is not a mamtp checkpoint ({reason})")


def is_sb3_model(path: str | Path) -> bool:
    """Whether ``path`` is a file saved by SB3's ``model.save`` (a zip archive whose first member
    is SB3's ``data``; a torch file's is ``<name>/data.pkl``). Read without SB3; a truncated
    model still counts."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(64)
    except OSError:
        return False
    if len(head) < 30 or head[:4] != _ZIP_MAGIC:
        return False
    name_length = int.from_bytes(head[26:28], "little")
    return head[30:30 + name_length] == b"data"


def load_checked(path: str | Path, kinds: tuple[str, ...] = ("train", "policy")) -> dict:
    """Load a checkpoint with ``weights_only=True`` and check its format tag and kind; anything
    else (random bytes, text, a truncated file, a torch file of something else) is refused with
    a one-line :class:`CheckpointError` of ours."""
    p = Path(path)
    if p.is_dir():
        raise CheckpointError(f"checkpoint {str(path)!r} is a folder, not a checkpoint file")
    if not p.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
    with open(p, "rb") as fh:
        head = fh.read(len(_ZIP_MAGIC))
    if not head:
        raise _not_ours(p, "an empty file")
    if head != _ZIP_MAGIC:
        raise _not_ours(p, "not a torch file")
    if is_sb3_model(p):
        raise _not_ours(p, "an SB3 model (a PPO policy), not a MATD3 checkpoint")
    try:
        data = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many kinds; the reason given is ours
        if isinstance(exc, pickle.UnpicklingError) and "weights only" in str(exc).lower():
            raise _not_ours(p, "a torch file of other objects than tensors and plain data") from None
        raise _not_ours(p, "a truncated or damaged torch file") from None
    if not isinstance(data, dict):
        raise _not_ours(p, f"a torch file of a {type(data).__name__}, not of a checkpoint dict")
    if data.get("format") != FORMAT:
        tag = data.get("format")
        raise _not_ours(p, "a torch file without a format tag" if tag is None else
                        f"format tag {str(tag)[:40]!r}, expected {FORMAT!r}")
    if data.get("version") != VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format version {data.get('version')!r}; "
            f"this code reads version {VERSION}"
        )
    if data.get("kind") not in kinds:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is a {data.get('kind')!r} checkpoint; expected {kinds}"
        )
    return data


# ---- policy files ----
def policy_payload(agent: MATD3, cfg: TrainConfig, task: TaskConfig, leader: int | None,
                   episode: int, env_steps: int, seed: int) -> dict[str, Any]:
    """The content of a policy file: the actors, the leader (-1: none) and their provenance."""
    return {
        "format": FORMAT, "version": VERSION, "kind": "policy",
        "algo": str(cfg.algo),  # a plain str (weights_only), not the Algo enum
        "n_agents": agent.n, "obs_dim": agent.obs_dim,
        "hidden": list(cfg.hidden), "leader": -1 if leader is None else int(leader),
        "actor_skip": flat_skip(skip_pairs(agent.actor_skip)),
        "actor_residual_bound": agent.actor.residual_bound,
        "actor_prior": "" if agent.actor_prior is None else agent.actor_prior.name,
        "actor": {k: v.detach().cpu() for k, v in agent.actor.state_dict().items()},
        "episode": int(episode), "env_steps": int(env_steps), "seed": int(seed),
        "task": task.to_dict(), "train": cfg.to_dict(),
    }


def snapshots(run_dir: str | Path) -> list[tuple[int, Path]]:
    """(episode, path) of each evaluated policy a run kept (``snapshots/policy_epNNNNNN.pt``),
    oldest first."""
    paths = sorted((Path(run_dir) / "snapshots").glob("policy_ep*.pt"))
    return [(int(p.stem.removeprefix("policy_ep")), p) for p in paths]


def averaged_policy(snapshots: Sequence[str | Path]) -> dict[str, Any]:
    """A policy file's content whose actor weights are the mean of those of ``snapshots``
    (policy files of one run, oldest first); the rest (leader, episode, ...) is the last's,
    plus ``averaged_episodes``, the episodes of the policies averaged."""
    files = [torch.load(p, weights_only=True) for p in snapshots]
    if not files:
        raise CheckpointError("no policy to average")
    last = dict(files[-1])
    last["actor"] = {k: torch.stack([f["actor"][k] for f in files]).mean(0) for k in last["actor"]}
    last["averaged_episodes"] = [int(f["episode"]) for f in files]
    return last


@dataclass(frozen=True)
class PolicyFile:
    """The actors of a policy file (or of a training checkpoint) and what they were trained on."""

    path: Path
    actor: StackedMLP  # in eval mode
    leader: int | None  # the actor every pursuer uses (DAO); None: each pursuer its own
    obs_dim: int
    trained_task: dict[str, Any]  # the file's task table ({} in files older than it)

    @property
    def n_actors(self) -> int:
        return self.actor.groups

    @property
    def observe_rates(self) -> bool:
        """Whether the actors observe the rate entries (files older than the option: no)."""
        return bool(self.trained_task.get("observe_rates", False))


def read_policy(path: str | Path) -> PolicyFile:
    """The actors of a ``policy.pt`` or a run's ``checkpoint.pt`` (one-line
    :class:`CheckpointError` for a missing, truncated, foreign or incomplete file)."""
    p = Path(path)
    data = load_checked(p)
    try:
        n, obs_dim = int(data["n_agents"]), int(data["obs_dim"])
        hidden = [int(h) for h in data["hidden"]]
        leader = int(data["leader"])
        skip = [float(v) for v in data.get("actor_skip") or []]
        bound = float(data.get("actor_residual_bound", 0.0))  # files older than the bound: 0
        trained = data.get("task") if isinstance(data.get("task"), dict) else {}
        prior = prior_from_file(str(data.get("actor_prior", "")), trained)  # older files: ""
        actor = StackedMLP(n, [obs_dim, *hidden, 1], out_tanh=True, skip=skip,
                           residual_bound=bound, prior=prior)
        actor.load_state_dict(data["actor"])
    except (KeyError, TypeError, RuntimeError, ValueError) as exc:
        raise CheckpointError(f"checkpoint {str(p)!r} is incomplete or damaged ({exc!s:.80})")\
            from None
    actor.eval()
    return PolicyFile(p, actor, None if leader < 0 else leader, obs_dim, dict(trained))


def checkpoint_info(path: str | Path) -> dict:
    """The JSON-able metadata of a checkpoint (task, train config, episode, leader)."""
    data = load_checked(path)
    keys = ("kind", "n_agents", "obs_dim", "hidden", "leader", "episode", "env_steps", "seed",
            "algo", "task")
    return {k: data[k] for k in keys if k in data}


# ---- training checkpoints ----
@dataclass
class TrainState:
    """What a training checkpoint holds: the learner, its replay buffer and the run's counters."""

    agent: MATD3
    buffer: ReplayBuffer
    recent_returns: deque[np.ndarray]  # per-pursuer returns of the last finished episodes
    recent_steps: deque[int]
    recent_success: deque[bool]
    episode: int = 0  # finished training episodes
    env_steps: int = 0  # collected transitions
    wall_before: float = 0.0  # s of training before this process (resumed runs)
    leader: int | None = None  # DAO: the leading actor (None: each pursuer its own)
    dao_period: int = 0  # DAO: leader picks made
    best_score: float = -math.inf  # of the best evaluation so far (policy_best.pt)


CHECKPOINT_NAMES = ("checkpoint.new.pt", "checkpoint.pt", "checkpoint.prev.pt")
REPLAY_NAMES = ("replay.new.pt", "replay.pt", "replay.prev.pt")


def to_saved(obj: Any) -> Any:
    """``obj`` (nested dicts, lists, numpy arrays, plain values) with every array a tensor: the
    form ``torch.load(weights_only=True)`` reads back; :func:`from_saved` inverts it."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.array(obj))
    if isinstance(obj, dict):
        return {k: to_saved(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_saved(v) for v in obj]
    return obj


def from_saved(obj: Any) -> Any:
    """The inverse of :func:`to_saved`: every tensor a numpy array (a copy)."""
    if isinstance(obj, torch.Tensor):
        return obj.numpy().copy()
    if isinstance(obj, dict):
        return {k: from_saved(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [from_saved(v) for v in obj]
    return obj


def rng_state(rng: np.random.Generator) -> str:
    """A numpy generator's state as a JSON string (its 128-bit ints survive weights_only)."""
    return json.dumps(rng.bit_generator.state)


def rng_from_state(text: str) -> np.random.Generator:
    """A generator in the state :func:`rng_state` saved."""
    state = json.loads(text)
    rng = np.random.Generator(getattr(np.random, state["bit_generator"])())
    rng.bit_generator.state = state
    return rng


def has_checkpoint(run_dir: str | Path) -> bool:
    """Whether a run folder holds a training checkpoint file (newest, previous or unrotated)."""
    return any((Path(run_dir) / name).is_file() for name in CHECKPOINT_NAMES)


def save_training(path_dir: str | Path, state: TrainState, cfg: TrainConfig, task: TaskConfig,
                  seed: int, wall_s: float, resume: dict[str, Any] | None = None) -> None:
    """Write a checkpoint pair, keeping the previous one: ``replay.new.pt`` then
    ``checkpoint.new.pt`` (each atomically, both with one fresh ``token``), then the rotation
    ``*.pt`` -> ``*.prev.pt``, ``*.new.pt`` -> ``*.pt``. A kill at any instant leaves one
    complete pair (matched by token: :func:`read_training`). ``resume``: the run's streams,
    schedule and environments (exact resume; plain data and tensors)."""
    run_dir = Path(path_dir)
    token = uuid.uuid4().hex
    save_atomic({"format": FORMAT, "version": VERSION, "kind": "train", "token": token,
                 "replay": state.buffer.state_dict()}, run_dir / REPLAY_NAMES[0])
    n = state.agent.n
    save_atomic({
        **policy_payload(state.agent, cfg, task, state.leader, state.episode, state.env_steps,
                         seed),
        "kind": "train", "token": token, "agent": state.agent.state_dict(),
        "wall_s": float(wall_s), "dao_period": state.dao_period, "best_score": state.best_score,
        "recent_returns": torch.tensor(np.array(list(state.recent_returns), dtype=np.float64)
                                       .reshape(-1, n)),
        "recent_steps": torch.tensor(list(state.recent_steps), dtype=torch.int64),
        "recent_success": torch.tensor(list(state.recent_success), dtype=torch.bool),
        **({} if resume is None else {"resume": resume}),
    }, run_dir / CHECKPOINT_NAMES[0])
    for _, cur, prev in (CHECKPOINT_NAMES, REPLAY_NAMES):
        if (run_dir / cur).is_file():
            os.replace(run_dir / cur, run_dir / prev)
    for new, cur, _ in (CHECKPOINT_NAMES, REPLAY_NAMES):
        os.replace(run_dir / new, run_dir / cur)


def read_training(path_dir: str | Path) -> dict[str, Any]:
    """The newest complete checkpoint pair of a run folder: the checked checkpoint, with its
    replay (the file of the same token; old files, without tokens: ``checkpoint.pt`` with
    ``replay.pt``) under ``"replay"``, and under ``"notice"`` a one-line note when it is not
    ``checkpoint.pt`` + ``replay.pt`` (a newest file missing, damaged or unmatched), else None,
    and under ``"pair"`` the pair's two file names (:func:`adopt_pair`).
    :func:`restore_training` puts it into a fresh :class:`TrainState`."""
    run_dir = Path(path_dir)
    found, problems = [], []
    for name in CHECKPOINT_NAMES:
        try:
            found.append((name, load_checked(run_dir / name, kinds=("train",))))
        except CheckpointError as exc:
            if name == "checkpoint.pt" or (run_dir / name).is_file():
                problems.append(f"{name}: {exc}")
    found.sort(key=lambda nc: (-int(nc[1]["episode"]), -int(nc[1]["env_steps"])))
    replays: dict[str, Any] = {}
    for name, data in found:
        replay_name = _matching_replay(run_dir, name, data.get("token"), replays)
        if replay_name is None:
            problems.append(f"{name} has no matching replay file")
            continue
        notice = None
        if (name, replay_name) != ("checkpoint.pt", "replay.pt"):
            notice = (f"resume: {run_dir}: {problems[0] if problems else 'unrotated save'}; "
                      f"resuming from {name} + {replay_name} (episode {int(data['episode'])})")
        return {**data, "replay": replays[replay_name]["replay"], "notice": notice,
                "pair": [name, replay_name]}
    raise CheckpointError(f"--resume {str(run_dir)!r}: no complete checkpoint pair to continue "
                          f"from ({'; '.join(problems)[:300]})")


def adopt_pair(run_dir: str | Path, pair: Sequence[str]) -> None:
    """Give the pair a resume continues from (``read_training``'s ``"pair"``) the names
    ``checkpoint.pt`` + ``replay.pt`` (the replay first: the two stay matched by token), so
    that the next saves keep two complete pairs again."""
    run_dir = Path(run_dir)
    for name, canonical in list(zip(pair, ("checkpoint.pt", "replay.pt"), strict=True))[::-1]:
        if name != canonical:
            os.replace(run_dir / name, run_dir / canonical)


def _matching_replay(run_dir: Path, name: str, token: str | None, cache: dict[str, Any]
                     ) -> str | None:
    """The replay file that belongs with checkpoint ``name`` (loaded into ``cache``)."""
    names = REPLAY_NAMES if token is not None else (("replay.pt",) if name == "checkpoint.pt"
                                                    else ())
    for replay_name in names:
        if replay_name not in cache:
            try:
                cache[replay_name] = load_checked(run_dir / replay_name, kinds=("train",))
            except CheckpointError:
                cache[replay_name] = {}
        if cache[replay_name] and cache[replay_name].get("token") == token:
            return replay_name
    return None


def restore_training(state: TrainState, data: dict[str, Any]) -> None:
    """Load a :func:`read_training` checkpoint into ``state`` (made for the run's config)."""
    state.agent.load_state_dict(data["agent"])
    state.buffer.load_state_dict(data["replay"])
    state.episode, state.env_steps = int(data["episode"]), int(data["env_steps"])
    state.wall_before, state.dao_period = float(data["wall_s"]), int(data["dao_period"])
    state.best_score = float(data.get("best_score", -math.inf))
    state.leader = None if int(data["leader"]) < 0 else int(data["leader"])
    for r in data["recent_returns"].numpy():
        state.recent_returns.append(r)
    state.recent_steps.extend(int(s) for s in data["recent_steps"])
    state.recent_success.extend(bool(s) for s in data["recent_success"])
