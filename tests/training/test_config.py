"""The training config: one validation mechanism with the task's (mamtp_mj.config.Table), the
Algo enum through TOML and checkpoints, the removed options, the PN gains' one definition."""

from __future__ import annotations

import io
import math
import tomllib
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path

import pytest
import torch
from hypothesis import given
from hypothesis import strategies as st
from mamtp.training.config import (
    REMOVED_OPTIONS,
    TRAIN_FIELDS,
    TRAIN_TABLE,
    Algo,
    TrainConfig,
    TrainConfigError,
    config_to_toml,
    drop_removed_options,
    load_config,
    read_run_config,
    train_from_dict,
)

from mamtp_mj.config import ConfigError, Table
from mamtp_mj.evaluation.scripted import PN_GAIN, PN_PURSUIT_GAIN
from mamtp_mj.task import TaskConfig

ROOT = Path(__file__).resolve().parents[2]
INT_FIELDS = sorted(n for n, k in TRAIN_TABLE.kinds.items() if k.base is int)
FLOAT_FIELDS = sorted(n for n, k in TRAIN_TABLE.kinds.items() if k.base is float)
# the removed options, off and on, as TOML values
OFF_TOML = {"pursuit_prior": "false", "train_speeds": "[]", "n_step": "1",
            "critic_layer_norm": "false", "shared_actor": "false", "actor_others": '"batch"',
            "reward_scale": "1.0", "velocity_lag": "0.0", "apf_lead": "0.0"}
ON_TOML = {"pursuit_prior": "true", "train_speeds": "[0.8, 1.0]", "n_step": "3",
           "critic_layer_norm": "true", "shared_actor": "true", "actor_others": '"current"',
           "reward_scale": "0.01", "velocity_lag": "0.2", "apf_lead": "0.1"}


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert msg and len(msg.splitlines()) == 1, msg
    return msg


# ---- properties of the validation ----
@given(st.text(min_size=1).filter(lambda k: k not in TRAIN_FIELDS))
def test_any_unknown_train_key_is_refused_naming_it(key: str) -> None:
    with pytest.raises(TrainConfigError) as exc:
        train_from_dict({key: 1, "episodes": 5})
    msg = _one_line(exc)
    assert f"unknown train key {key!r}" in msg


@given(st.sampled_from(INT_FIELDS), st.booleans())
def test_a_bool_for_an_int_field_is_refused(name: str, value: bool) -> None:
    with pytest.raises(TrainConfigError) as exc:
        train_from_dict({name: value})
    assert f"train field {name}={value!r} is not allowed: must be an integer" == _one_line(exc)


@given(st.sampled_from(FLOAT_FIELDS), st.booleans())
def test_a_bool_for_a_float_field_is_refused(name: str, value: bool) -> None:
    with pytest.raises(TrainConfigError) as exc:
        train_from_dict({name: value})
    assert _one_line(exc).startswith(f"train field {name}={value!r} is not allowed: must be a number")


@given(st.sampled_from(FLOAT_FIELDS), st.sampled_from([math.nan, math.inf, -math.inf]))
def test_non_finite_floats_are_refused(name: str, value: float) -> None:
    with pytest.raises(TrainConfigError) as exc:
        train_from_dict({name: value})
    assert f"{name}=" in _one_line(exc) and "finite" in _one_line(exc)


@given(st.integers(0, 10))
def test_an_int_is_accepted_for_a_float_field_and_stored_as_a_float(value: int) -> None:
    cfg = train_from_dict({"turn_penalty": value, "collision_margin": value})
    assert type(cfg.turn_penalty) is float and cfg.turn_penalty == value
    assert type(cfg.collision_margin) is float


@given(st.text().filter(lambda s: s not in {a.value for a in Algo}))
def test_algo_outside_the_enum_is_refused_listing_the_values(value: str) -> None:
    with pytest.raises(TrainConfigError) as exc:
        train_from_dict({"algo": value})
    assert "one of ['matd3', 'dao-matd3']" in _one_line(exc)


@pytest.mark.parametrize("algo", list(Algo))
def test_every_algo_round_trips_through_toml_as_a_plain_string(algo: Algo, tmp_path: Path) -> None:
    task, cfg = TaskConfig(), TrainConfig(algo=algo.value)
    assert cfg.algo is algo and cfg == TrainConfig(algo=algo)
    text = config_to_toml(task, cfg)
    assert f'algo = "{algo.value}"' in text  # what older code reads
    raw = tomllib.loads(text)
    assert type(raw["train"]["algo"]) is str and type(raw["task"]["evader_path"]) is str
    path = tmp_path / "config.toml"
    path.write_text(text)
    task2, cfg2 = load_config(path)
    assert task2 == task and cfg2 == cfg.resolved(task) and cfg2.algo is algo


def test_to_dict_is_plain_and_loads_with_weights_only() -> None:
    """A checkpoint holds task.to_dict() and cfg.to_dict(): no enum may reach it."""
    cfg = TrainConfig(algo="matd3")
    data = {"train": cfg.to_dict(), "task": TaskConfig(evader_path="circle").to_dict(),
            "algo": str(cfg.algo)}
    assert type(data["train"]["algo"]) is str and type(data["algo"]) is str
    assert data["train"]["hidden"] == [64, 64]
    buf = io.BytesIO()
    torch.save(data, buf)
    buf.seek(0)
    back = torch.load(buf, weights_only=True)
    assert train_from_dict(back["train"]) == cfg
    assert back["task"]["evader_path"] == "circle"


def test_direct_construction_is_checked_like_a_mapping() -> None:
    assert TrainConfig(hidden=[16, 8]).hidden == (16, 8)  # a list becomes the tuple
    with pytest.raises(TrainConfigError) as exc:
        TrainConfig(hidden=(16, True))
    assert "hidden=" in _one_line(exc) and "list of integers" in _one_line(exc)
    with pytest.raises(TrainConfigError) as exc:
        TrainConfig(hidden=())
    assert "a non-empty list of positive integers" in _one_line(exc)
    with pytest.raises(TrainConfigError) as exc:
        TrainConfig(gamma=1.0)
    assert _one_line(exc) == "train field gamma=1.0 is not allowed: must be in [0, 1)"
    with pytest.raises(TrainConfigError) as exc:
        TrainConfig(device="tpu")
    assert "device='tpu'" in _one_line(exc)


def test_the_task_and_training_errors_share_one_base() -> None:
    from mamtp_mj.task import TaskError

    assert issubclass(TaskError, ConfigError) and issubclass(TrainConfigError, ConfigError)
    assert issubclass(ConfigError, ValueError)


# ---- the generic table on its own ----
class Colour(StrEnum):
    RED = "red"
    BLUE = "blue"


@dataclass(frozen=True)
class Toy:
    count: int = 1
    scale: float = 1.0
    on: bool = False
    colour: Colour = Colour.RED
    widths: tuple[int, ...] = (1,)
    limit: int | None = None

    def __post_init__(self) -> None:
        TOY.check_types(self)
        TOY.check(self, ("count", "limit"), lambda v: v is None or v >= 1, "must be at least 1")


TOY = Table(Toy, "toy")


def test_the_table_builds_checks_and_writes_plain_values() -> None:
    toy = TOY.from_dict({"count": 2, "scale": 3, "colour": "blue", "widths": [4, 5]})
    assert toy == Toy(2, 3.0, False, Colour.BLUE, (4, 5), None) and type(toy.scale) is float
    assert TOY.to_dict(toy) == {"count": 2, "scale": 3.0, "on": False, "colour": "blue",
                                "widths": [4, 5], "limit": None}
    assert type(TOY.to_dict(toy)["colour"]) is str
    cases = [({"count": True}, "toy field count=True is not allowed: must be an integer"),
             ({"on": 1}, "toy field on=1 is not allowed: must be true or false"),
             ({"colour": "green"}, "toy field colour='green' is not allowed: one of ['red', 'blue']"),
             ({"widths": [1.5]}, "toy field widths=[1.5] is not allowed: must be a list of integers"),
             ({"limit": 0}, "toy field limit=0 is not allowed: must be at least 1"),
             ({"size": 1}, "toy: unknown toy key 'size'; known keys: count, scale, on, colour, "
                           "widths, limit")]
    for data, message in cases:
        with pytest.raises(ConfigError) as exc:
            TOY.from_dict(data)
        assert _one_line(exc) == message


# ---- removed options ----
def test_the_removed_options_toml_values_are_their_off_values() -> None:
    assert set(OFF_TOML) == set(ON_TOML) == set(REMOVED_OPTIONS)
    for key, removed in REMOVED_OPTIONS.items():
        assert tomllib.loads(f"v = {OFF_TOML[key]}")["v"] == removed.off
        assert tomllib.loads(f"v = {ON_TOML[key]}")["v"] != removed.off
    # the five learner options tried and not kept were last in 977c9c0
    assert {k for k, r in REMOVED_OPTIONS.items() if r.commit == "977c9c0"} == {
        "n_step", "critic_layer_norm", "shared_actor", "actor_others", "reward_scale"}
    # the lagged 2D training model's options (the remedy_v1.0 sweep) were last in 9704d35
    assert {k for k, r in REMOVED_OPTIONS.items() if r.commit == "9704d35"} == {
        "velocity_lag", "apf_lead"}


@pytest.mark.parametrize("value", ["off", "on"])
@pytest.mark.parametrize("key", sorted(REMOVED_OPTIONS))
def test_a_config_that_sets_a_removed_option_is_refused(key: str, value: str,
                                                        tmp_path: Path) -> None:
    """Off or on: a config a person writes may not name it; the line names its last commit."""
    assert key not in TRAIN_FIELDS
    path = tmp_path / "c.toml"
    toml = (OFF_TOML if value == "off" else ON_TOML)[key]
    path.write_text(f"[task]\nn_pursuers = 3\n[train]\n{key} = {toml}\n")
    commit = REMOVED_OPTIONS[key].commit
    with pytest.raises(TrainConfigError) as exc:
        load_config(path)
    assert _one_line(exc) == (
        f"{path}: unknown train key {key!r}: the option was removed after its trial; commit "
        f"{commit} is the last to have it (git checkout {commit} reruns this config)")
    with pytest.raises(TrainConfigError, match=f"unknown train key {key!r}: .* commit {commit}"):
        TrainConfig().replace(**{key: tomllib.loads(f"v = {toml}")["v"]})


def _with_removed_options(text: str, values: dict[str, str]) -> str:
    """A run config.toml's text with the removed options not in it added at ``values``."""
    missing = "".join(f"{k} = {v}\n" for k, v in values.items() if f"\n{k} = " not in text)
    return text.replace("[train]\n", "[train]\n" + missing)


def test_an_old_run_config_with_the_removed_options_off_still_reads(tmp_path: Path) -> None:
    shipped = ROOT / "training" / "shipped" / "config.toml"
    text = shipped.read_text()
    assert "pursuit_prior = false" in text and "train_speeds = []" in text  # an older file
    assert "\nvelocity_lag = 0.0\n" in text and "\napf_lead = 0.0\n" in text  # the lagged model's
    task, cfg = read_run_config(shipped)
    assert cfg == load_config(ROOT / "configs" / "train" / "3v3_dao_matd3_pn.toml")[1]
    assert task.observe_rates and cfg.pn_prior
    with pytest.raises(TrainConfigError, match="unknown train key 'apf_lead': .* commit 9704d35"):
        load_config(shipped)  # only the run reader drops them (the first by name)
    old = tmp_path / "config.toml"
    old.write_text(_with_removed_options(text, OFF_TOML))  # every removed option, off
    assert set(REMOVED_OPTIONS) <= set(tomllib.loads(old.read_text())["train"])
    assert read_run_config(old) == (task, cfg)
    for key, removed in REMOVED_OPTIONS.items():
        on = tmp_path / f"{key}.toml"
        on.write_text(old.read_text().replace(f"\n{key} = {OFF_TOML[key]}\n",
                                              f"\n{key} = {ON_TOML[key]}\n"))
        with pytest.raises(TrainConfigError) as exc:
            read_run_config(on)
        line = _one_line(exc)
        assert line.startswith(f"train field {key}=") and "removed" in line
        assert f"commit {removed.commit} is the last to have it" in line
    assert drop_removed_options({"pursuit_prior": False, "train_speeds": [], "n_step": 1,
                                 "reward_scale": 1.0, "velocity_lag": 0.0, "apf_lead": 0.0,
                                 "episodes": 3}) == {"episodes": 3}


def test_the_shipped_fast_run_with_the_removed_options_off_still_reads() -> None:
    """training/shipped/fast was written while reward_scale (at 1.0) and the lagged model's
    options (at 0.0) existed."""
    path = ROOT / "training" / "shipped" / "fast" / "config.toml"
    text = path.read_text()
    assert "reward_scale = 1.0" in text
    assert "\nvelocity_lag = 0.0\n" in text and "\napf_lead = 0.0\n" in text
    task, cfg = read_run_config(path)
    assert not {"reward_scale", "velocity_lag", "apf_lead"} & set(cfg.to_dict())
    assert task.n_pursuers >= 1


@pytest.mark.slow
def test_an_old_run_folder_resumes(tmp_path: Path) -> None:
    """A run folder whose config.toml still holds the removed options (off) continues."""
    from mamtp.training.run import train

    task = TaskConfig(max_steps=25)
    cfg = TrainConfig(episodes=8, batch_size=32, replay_size=300, hidden=(16,), num_envs=4,
                      warmup_steps=64, updates_per_step=0.25, dao_epsilon=4, eval_every=4,
                      eval_episodes=4, checkpoint_every=4)
    run = tmp_path / "run"
    train((task, cfg), run, seed=0, episodes=4, progress=False)
    config = run / "config.toml"
    config.write_text(_with_removed_options(config.read_text(), OFF_TOML))
    assert set(REMOVED_OPTIONS) <= set(tomllib.loads(config.read_text())["train"])
    summary = train(None, resume=run, episodes=8, progress=False)
    assert summary["episodes"] >= 8


# ---- every shipped training config, and the PN gains ----
@pytest.mark.parametrize("path", sorted((ROOT / "configs" / "train").glob("*.toml")),
                         ids=lambda p: p.name)
def test_every_shipped_training_config_loads(path: Path) -> None:
    task, cfg = load_config(path)
    assert isinstance(cfg.algo, Algo) and cfg.replay_size > 0
    assert not set(REMOVED_OPTIONS) & set(tomllib.loads(path.read_text()).get("train", {}))


def test_the_pn_prior_defaults_are_the_scripted_pn_gains() -> None:
    cfg = TrainConfig()
    assert (cfg.pn_gain, cfg.pn_pursuit_gain) == (PN_GAIN, PN_PURSUIT_GAIN)
    assert TRAIN_TABLE.defaults["pn_gain"] is PN_GAIN
    assert TRAIN_TABLE.defaults["pn_pursuit_gain"] is PN_PURSUIT_GAIN
    with pytest.raises(TrainConfigError) as exc:  # a gain without the prior
        TrainConfig(pn_gain=PN_GAIN + 1)
    assert f"leave it at {PN_GAIN}" in _one_line(exc)
