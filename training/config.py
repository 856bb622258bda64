"""Training configuration: one frozen dataclass holding every MATD3 / DAO-MATD3 hyperparameter.

A training TOML file has a ``[task]`` table (the task's fields, ``mamtp_mj.task``) and a
``[train]`` table (the fields of :class:`TrainConfig`), and may name a ``base``: another training
TOML, by a path relative to the file, whose tables it changes (:func:`read_tables`: a variant
holds only what it changes). Any other key is refused with a one-line error.
``replay_size`` left out (or 0) resolves to the paper's value: 1e5, 2e5 when n > 6.
The checks are the task's (:class:`mamtp_mj.config.Table`): the same types, the same one-line
errors. ``algo`` is a :class:`Algo` (a plain string in TOML).

Options removed after their trials are :data:`REMOVED_OPTIONS` (docs/training.md): a config
that sets one is refused in one line naming the last commit that had it (so its results stay
reproducible from git); a run folder written before the removal, which holds them at their
"off" values, still reads (:func:`read_run_config`).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, NamedTuple

from mamtp_mj.config import ConfigError, Table
from mamtp_mj.evaluation.scripted import PN_GAIN, PN_PURSUIT_GAIN
from mamtp_mj.task import FIELD_NAMES as TASK_FIELDS
from mamtp_mj.task import LARGE_TEAM, TASK_TABLE, TaskConfig, task_from_dict


class Algo(StrEnum):
    """The training algorithms (paper Section 4.3)."""

    MATD3 = "matd3"
    DAO_MATD3 = "dao-matd3"  # Algorithm 1: a leader's actor acts for every pursuer


ALGOS = tuple(a.value for a in Algo)


class LrSchedule(StrEnum):
    """How the actors' and critics' learning rates move over a run (learner-only)."""

    CONSTANT = "constant"  # actor_lr and critic_lr throughout (the paper)
    LINEAR = "linear"  # times 1 - floor(20 e / episodes) / 20 after e episodes: 1, 0.95 ... 0.05


class FinalLeader(StrEnum):
    """Which actor leads in a DAO run's final policy (learner-only)."""

    LAST = "last"  # the last leader Algorithm 1 picked (by the pursuers' recent returns)
    EVALUATED = "evaluated"  # each actor evaluated as leader on the run's evaluation episodes


class FinalLeaderBy(StrEnum):
    """What ``final_leader = "evaluated"`` ranks the candidates by (learner-only)."""

    SUCCESS = "success"  # the highest success, then fewer mean steps of successes
    SCORE = "score"  # the model-selection score of policy_best.pt: success - 0.5 steps / max_steps


class DaoLeaderPick(StrEnum):
    """How DAO-MATD3 picks its leader every ``dao_epsilon`` episodes during training."""

    RETURNS = "returns"  # Algorithm 1: the pursuer with the highest mean recent return
    EVALUATED = "evaluated"  # beyond the paper: each actor evaluated as every pursuer's leader


# The fields that only decide which policy a finished run delivers (mamtp.training.run.deliver),
# never how it trains: finished runs can be delivered again under other values.
DELIVERY_FIELDS = ("average_last", "final_leader", "final_leader_episodes", "final_leader_by")

LR_STEPS = 20  # the linear schedule's steps (of 5 % of the episodes each)



class Removed(NamedTuple):
    """A retired option: its "off" value, and the last commit whose trainer had it."""

    off: Any
    commit: str


TRIED_COMMIT = "977c9c0"  # the last commit with the five learner options tried and not kept
LAGGED_COMMIT = "9704d35"  # the last commit with the lagged 2D training model (remedy_v1.0)

# Options removed from TrainConfig after their trials (docs/training.md), each with its "off"
# value and the last commit that had it (``git checkout COMMIT`` reruns a config that sets it).
# A run's config.toml (or a sweep's sweep.toml) written before the removal holds them at their
# off values: read_run_config drops them there; a config a person writes may not name them.
REMOVED_OPTIONS: dict[str, Removed] = {
    "pursuit_prior": Removed(False, "a455220"),  # a fixed pure-pursuit skip (the pn_prior stayed)
    "train_speeds": Removed([], "a455220"),  # training environments at several relative speeds
    "n_step": Removed(1, TRIED_COMMIT),  # n-step critic targets
    "critic_layer_norm": Removed(False, TRIED_COMMIT),  # a layer norm in the critics
    "shared_actor": Removed(False, TRIED_COMMIT),  # one actor's parameters for every pursuer
    "actor_others": Removed("batch", TRIED_COMMIT),  # the others' current actions in actor steps
    "reward_scale": Removed(1.0, TRIED_COMMIT),  # the critics' reward times this
    "velocity_lag": Removed(0.0, LAGGED_COMMIT),  # s: the lagged 2D model's velocity lag
    "apf_lead": Removed(0.0, LAGGED_COMMIT),  # s: its APF repulsion from predicted positions
}


class TrainConfigError(ConfigError):
    """A bad training config value (one-line message)."""


@dataclass(frozen=True)
class TrainConfig:
    """Every hyperparameter of one training run (paper Section 5.1 defaults where it gives one).

    Counts are in episodes, (joint) transitions or gradient steps as named; a transition is one
    policy step of one environment (all pursuers together).
    """

    algo: Algo = Algo.DAO_MATD3  # "matd3" or "dao-matd3" (Algorithm 1)
    episodes: int = 10_000  # training episodes (paper: 10,000 for n <= 6)
    gamma: float = 0.95  # discount factor (paper)
    batch_size: int = 1024  # transitions per gradient step (paper)
    actor_lr: float = 1e-3  # Adam learning rate of the actors (paper: 1e-3)
    critic_lr: float = 1e-3  # Adam learning rate of the critics (paper: 1e-3)
    replay_size: int = 0  # ring-buffer capacity in transitions; 0: 1e5 (2e5 when n > 6)
    hidden: tuple[int, ...] = (64, 64)  # hidden layer widths of actors and critics (ReLU)
    tau: float = 0.01  # soft target update rate: target <- tau * online + (1 - tau) * target
    policy_delay: int = 2  # critic steps per actor + target step (TD3 delayed update)
    target_noise: float = 0.2  # std of the smoothing noise on every target action (in [-1, 1])
    target_noise_clip: float = 0.5  # the smoothing noise is clipped to +- this
    expl_noise: float = 0.3  # std of the Gaussian exploration noise at the start
    expl_noise_final: float = 0.05  # ... decayed linearly to this ...
    expl_decay_episodes: int = 5_000  # ... over this many episodes
    warmup_steps: int = 10_000  # transitions with uniform random actions before learning
    updates_per_step: float = 0.0625  # gradient steps per collected transition (UTD ratio)
    num_envs: int = 64  # 2D environments stepped together
    dao_epsilon: int = 100  # DAO: episodes between leader picks (paper: 100)
    eval_every: int = 500  # episodes between evaluations
    eval_episodes: int = 100  # episodes per evaluation during training
    eval_seed: int = 1_000_003  # seed of the evaluation episodes (separate from training)
    checkpoint_every: int = 1_000  # episodes between checkpoints
    pn_prior: bool = False  # actor = tanh(MLP(o) + pn_pursuit_gain * alpha_iT / w_max
    #   + pn_gain * LOS rate / w_max): a residual on proportional navigation (needs the task's
    #   observe_rates; a fixed skip, not learned; the MLP's output layer starts at zero, so an
    #   untrained actor is the prior; off = the paper)
    pn_gain: float = PN_GAIN  # N of the pn_prior: turn per step = N x the LOS change per step
    #   (the scripted PN pursuer's gains, mamtp_mj.evaluation.scripted)
    pn_pursuit_gain: float = PN_PURSUIT_GAIN  # pure-pursuit share of the pn_prior (alpha_iT / w_max)
    encircle_prior: bool = False  # beyond the paper: actor = tanh(residual + atanh(a_enc(o))),
    #   a_enc the scripted encircle pursuer's action (mamtp.training.priors; needs observe_rates; the
    #   MLP's output layer starts at zero, so an untrained actor flies encircle)
    residual_bound: float = 0.0  # with the prior: the MLP's part of the actor's pre-activation is
    #   residual_bound * tanh(MLP(o)), so the actor stays within reach of its prior (0: unbounded)
    turn_penalty: float = 0.0  # training-only reward shaping: minus this times the squared
    #   change of each pursuer's action from the last step (0 = the paper's reward); a smooth
    #   policy flies in MuJoCo as in 2D (docs/pursuit3d.md)
    collision_margin: float = 0.0  # training-only, m: the training environments judge a
    #   pursuer-pursuer collision at body_diameter + this centre distance (evaluation keeps the
    #   task's); a policy that keeps this much room flies in MuJoCo as in 2D (docs/pursuit3d.md)
    critic_grad_clip: float = 0.0  # learner-only: each critic network's gradient is scaled to an
    #   L2 norm of at most this before its Adam step (0: no clipping, the paper)
    average_last: float = 0.0  # learner-only: the final policy (policy.pt) is the mean of the
    #   actor weights of every policy evaluated in the last this fraction of the run (weight
    #   averaging of the kept snapshots, taken every eval_every episodes); 0: the last policy
    lr_schedule: LrSchedule = LrSchedule.CONSTANT  # learner-only: "constant" (the paper) or
    #   "linear": both learning rates fall in 20 equal steps of the run's episodes to 5 % of theirs
    final_leader: FinalLeader = FinalLeader.LAST  # learner-only: "last" (DAO: Algorithm 1's last
    #   pick; MATD3: every pursuer its own actor) or "evaluated": the final policy's leader is the
    #   actor with the highest success as every pursuer's leader on the run's evaluation
    #   episodes (MATD3, beyond the paper: also every pursuer its own actor as a candidate)
    final_leader_episodes: int = 0  # learner-only, with final_leader = "evaluated": the episodes
    #   (of eval_seed) each actor is scored on as leader; 0: eval_episodes
    final_leader_by: FinalLeaderBy = FinalLeaderBy.SUCCESS  # learner-only, with final_leader =
    #   "evaluated": rank the candidates by "success" (then fewer steps) or by "score", the
    #   model-selection score of policy_best.pt (success - 0.5 mean steps / max_steps)
    dao_leader_pick: DaoLeaderPick = DaoLeaderPick.RETURNS  # DAO: "returns" (Algorithm 1) or,
    #   beyond the paper, "evaluated": at each pick every actor flies every pursuer on
    #   eval_episodes fresh episodes (a seed of their own, neither eval_seed nor a training
    #   seed) and the best (highest success, then fewer steps) leads
    threads: int = 1  # torch.set_num_threads (measured on 2 cores: 1 is fastest)
    device: str = "cpu"  # torch device: "cpu" or "cuda"

    def __post_init__(self) -> None:
        TRAIN_TABLE.check_types(self)
        _validate(self)

    def resolved(self, task: TaskConfig) -> TrainConfig:
        """A copy with task-dependent defaults filled in (replay size for the team size);
        refuses a ``pn_prior`` on a task without ``observe_rates`` (one-line error)."""
        if self.pn_prior and not task.observe_rates:
            _fail("pn_prior", self.pn_prior, "needs the task's observe_rates = true (the LOS rate)")
        if self.encircle_prior and not task.observe_rates:
            _fail("encircle_prior", self.encircle_prior,
                  "needs the task's observe_rates = true (the target's motion)")
        if self.replay_size:
            return self
        size = 200_000 if task.n_pursuers > LARGE_TEAM else 100_000
        return dataclasses.replace(self, replay_size=size)

    def lr_factor(self, episode: int) -> float:
        """The learning rates' multiplier after ``episode`` finished episodes (:class:`LrSchedule`)."""
        if self.lr_schedule == LrSchedule.CONSTANT:
            return 1.0
        step = min(LR_STEPS - 1, LR_STEPS * episode // self.episodes)
        return 1.0 - step / LR_STEPS

    def replace(self, **changes: Any) -> TrainConfig:
        """A validated copy with some fields changed."""
        return train_from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        """Plain (TOML-able, weights_only-loadable) dict of every field: ``algo`` as its string,
        ``hidden`` a list."""
        return TRAIN_TABLE.to_dict(self)


TRAIN_TABLE = Table(TrainConfig, "train", TrainConfigError)
TRAIN_FIELDS = TRAIN_TABLE.field_names
_fail = TRAIN_TABLE.fail


def _validate(c: TrainConfig) -> None:
    """The value checks of a config whose field types are checked (``Table.check_types``)."""
    check = TRAIN_TABLE.check
    check(c, "hidden", lambda v: len(v) > 0 and all(h >= 1 for h in v),
          "a non-empty list of positive integers")
    check(c, ("episodes", "batch_size", "policy_delay", "num_envs", "dao_epsilon",
              "eval_every", "eval_episodes", "checkpoint_every", "threads",
              "expl_decay_episodes"), lambda v: v >= 1, "must be at least 1")
    check(c, "replay_size", lambda v: v >= 0, "must be >= 0 (0: the paper's size for the team)")
    if c.replay_size and c.replay_size < c.batch_size:
        _fail("replay_size", c.replay_size, f"must be at least batch_size={c.batch_size}")
    check(c, "warmup_steps", lambda v: v >= 0, "must be >= 0")
    check(c, "gamma", lambda v: 0.0 <= v < 1.0, "must be in [0, 1)")
    check(c, "tau", lambda v: 0.0 < v <= 1.0, "must be in (0, 1]")
    check(c, "collision_margin", lambda v: v >= 0, "must be >= 0 (m)")
    check(c, "turn_penalty", lambda v: v >= 0, "must be >= 0")
    check(c, ("actor_lr", "critic_lr"), lambda v: v > 0, "must be positive")
    check(c, ("target_noise", "target_noise_clip", "expl_noise", "expl_noise_final",
              "updates_per_step"), lambda v: v >= 0, "must be >= 0")
    check(c, "residual_bound", lambda v: v >= 0, "must be >= 0 (0: unbounded)")
    check(c, "critic_grad_clip", lambda v: v >= 0, "must be >= 0 (0: no clipping)")
    check(c, "average_last", lambda v: 0.0 <= v < 1.0, "must be in [0, 1) (0: the last policy)")
    check(c, "final_leader_episodes", lambda v: v >= 0, "must be >= 0 (0: eval_episodes)")
    if c.final_leader_episodes and c.final_leader != FinalLeader.EVALUATED:
        _fail("final_leader_episodes", c.final_leader_episodes,
              "sets how final_leader = 'evaluated' picks: set it too (or leave this at 0)")
    if c.final_leader_by != FinalLeaderBy.SUCCESS and c.final_leader != FinalLeader.EVALUATED:
        _fail("final_leader_by", str(c.final_leader_by),
              "sets how final_leader = 'evaluated' picks: set it too (or leave this 'success')")
    if c.dao_leader_pick != DaoLeaderPick.RETURNS and c.algo != Algo.DAO_MATD3:
        _fail("dao_leader_pick", str(c.dao_leader_pick), "picks DAO's leader: set algo = "
              "'dao-matd3' (or leave it 'returns')")
    if c.pn_prior and c.encircle_prior:
        _fail("encircle_prior", c.encircle_prior, "is one prior and pn_prior another: set one")
    if c.residual_bound > 0 and not (c.pn_prior or c.encircle_prior):
        _fail("residual_bound", c.residual_bound, "bounds a residual on the prior: set pn_prior "
              "or encircle_prior (or residual_bound = 0)")
    for name in ("pn_gain", "pn_pursuit_gain"):
        default = TRAIN_TABLE.defaults[name]
        check(c, name, lambda v: v >= 0, "must be >= 0")
        check(c, name, lambda v, d=default: c.pn_prior or v == d,
              f"is a gain of the pn_prior: set pn_prior = true (or leave it at {default})")
    check(c, "device", lambda v: v == "cpu" or v.startswith("cuda"), "'cpu' or 'cuda' (or 'cuda:N')")


def train_from_dict(data: Mapping[str, Any], source: str = "train") -> TrainConfig:
    """Build a :class:`TrainConfig` from a mapping, refusing unknown keys and the
    :data:`REMOVED_OPTIONS` (one-line error; a removed one names its last commit)."""
    _check_train_keys(data, source)
    return TRAIN_TABLE.from_dict(data, source)


def _check_train_keys(data: Mapping[str, Any], source: str) -> None:
    """Refuse a ``[train]`` key that is not a field (one line; a removed option's names the last
    commit that had it)."""
    for key in sorted(set(data) - set(TRAIN_FIELDS)):
        if key in REMOVED_OPTIONS:
            commit = REMOVED_OPTIONS[key].commit
            raise TrainConfigError(f"{source}: unknown train key {key!r}: the option was removed "
                                   f"after its trial; commit {commit} is the last to have it "
                                   f"(git checkout {commit} reruns this config)")
        raise TRAIN_TABLE.unknown_key_error(key, source)


def drop_removed_options(train: Mapping[str, Any], source: str = "train") -> dict[str, Any]:
    """A ``[train]`` table written before :data:`REMOVED_OPTIONS` went (an old run's
    ``config.toml``, a sweep's ``sweep.toml``), without them. Such a file holds them at their
    "off" value; one that had one on is refused (one line naming the option's last commit):
    this code cannot continue or repeat that run."""
    out = dict(train)
    for key, (off, commit) in REMOVED_OPTIONS.items():
        if key in out and out.pop(key) != off:
            _fail(key, train[key], f"the option was removed ({source}; docs/training.md): its "
                  f"only value now is {off!r}; commit {commit} is the last to have it "
                  f"(git checkout {commit} continues this run)")
    return out


TABLES = ("task", "train")  # a training TOML's tables; besides them it may name a ``base``


def merge_tables(lower: Mapping[str, Mapping[str, Any]], upper: Mapping[str, Mapping[str, Any]],
                 names: Sequence[str] = TABLES) -> dict[str, dict[str, Any]]:
    """The tables ``names``, each ``upper``'s keys over ``lower``'s (a key that ``upper`` sets
    replaces ``lower``'s value; the rest are ``lower``'s): a base under the file naming it."""
    return {name: {**lower.get(name, {}), **upper.get(name, {})} for name in names}


# Training configs removed as history only (no shipped file or committed result names them; the
# docs' trial log does), each with the last commit that had it.
REMOVED_CONFIGS: dict[str, str] = {
    "3v3_dao_matd3_margin.toml": TRIED_COMMIT,
    "3v3_dao_matd3_smooth.toml": TRIED_COMMIT,
    "3v3_dao_matd3_lagged.toml": TRIED_COMMIT,
}


def _read_toml(source: str | Path) -> dict[str, Any]:
    path = Path(source)
    if not path.is_file() and path.name in REMOVED_CONFIGS:
        commit = REMOVED_CONFIGS[path.name]
        raise TrainConfigError(f"training config {str(source)!r} does not exist: it was removed "
                               f"as history; commit {commit} is the last to have it (git show "
                               f"{commit}:configs/train/{path.name})")
    if not path.is_file():
        raise TrainConfigError(f"training config {str(source)!r} does not exist")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise TrainConfigError(f"{path}: not valid TOML: {exc}") from None


def _check_keys(raw: Mapping[str, Any], name: str) -> None:
    """Refuse, in one line naming the file ``name``, a key a training TOML does not hold."""
    unknown = sorted(set(raw) - {"base", *TABLES})
    if unknown:
        raise TrainConfigError(f"{name}: unknown top-level key {unknown[0]!r}; a training config "
                               "has only a base and [task] and [train] tables")
    for table in TABLES:
        if not isinstance(raw.get(table, {}), Mapping):
            raise TrainConfigError(f"{name}: {table} must be a table ([{table}])")
    for key in sorted(set(raw.get("task", {})) - set(TASK_FIELDS)):
        raise TASK_TABLE.unknown_key_error(key, name)
    _check_train_keys(raw.get("train", {}), name)


def read_tables(source: str | Path, _below: tuple[Path, ...] = ()) -> dict[str, dict[str, Any]]:
    """The ``[task]`` and ``[train]`` tables of the training TOML ``source`` over those of its
    ``base`` (a training TOML named by a path relative to the file; its own base under it, and
    so on). One-line errors naming the file: a missing base, a base cycle, an unknown key."""
    path = Path(source)
    raw = _read_toml(path)
    _check_keys(raw, str(source))
    own = {name: dict(raw.get(name, {})) for name in TABLES}
    if "base" not in raw:
        return own
    base = raw["base"]
    if not isinstance(base, str) or not base.endswith(".toml"):
        raise TrainConfigError(f"{source}: base={base!r} is not allowed: the path of a training "
                               "TOML, relative to this file")
    chain = (*_below, path.resolve())
    target = path.parent / base
    if target.resolve() in chain:
        names = [p.name for p in chain[chain.index(target.resolve()):]]
        raise TrainConfigError(f"{source}: base cycle: {' -> '.join([*names, target.name])}")
    if not target.is_file():
        raise TrainConfigError(f"{source}: base {base!r} does not exist (no file {target})")
    return merge_tables(read_tables(target, chain), own)


def _from_tables(raw: Mapping[str, Any], name: str) -> tuple[TaskConfig, TrainConfig]:
    unknown = sorted(set(raw) - set(TABLES))
    if unknown:
        raise TrainConfigError(
            f"{name}: unknown top-level key {unknown[0]!r}; "
            "a training config has only [task] and [train] tables"
        )
    task = task_from_dict(dict(raw.get("task", {})), source=name)
    train = train_from_dict(dict(raw.get("train", {})), source=name)
    return task, train.resolved(task)


def load_config(source: str | Path | dict[str, Any]) -> tuple[TaskConfig, TrainConfig]:
    """(task, resolved train config) of a training TOML file (over its ``base``,
    :func:`read_tables`) or of already-merged ``[task]`` and ``[train]`` tables."""
    if isinstance(source, dict):
        return _from_tables(source, "config")
    return _from_tables(read_tables(source), str(source))


def read_run_config(path: str | Path) -> tuple[TaskConfig, TrainConfig]:
    """(task, train config) of the ``config.toml`` a run wrote (``--resume``, the shipped run),
    also one written before the removal of :data:`REMOVED_OPTIONS`: they are dropped here."""
    raw = dict(_read_toml(path))
    if isinstance(raw.get("train"), Mapping):
        raw["train"] = drop_removed_options(raw["train"], source=str(path))
    return _from_tables(raw, str(path))


def config_to_toml(task: TaskConfig, train: TrainConfig) -> str:
    """The resolved ``[task]`` and ``[train]`` tables as one TOML document."""
    import tomli_w

    return tomli_w.dumps({"task": task.to_dict(), "train": train.to_dict()})
