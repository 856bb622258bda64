"""Training configs inherit (mamtp.training.config.read_tables): a TOML names a ``base`` by a path
relative to itself and holds only what it changes; the shipped variants load exactly as their
full copies at 977c9c0 did; missing bases, cycles and unknown keys are one-line errors."""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st
from mamtp.training.config import (
    REMOVED_CONFIGS,
    TRAIN_TABLE,
    TrainConfig,
    TrainConfigError,
    load_config,
    merge_tables,
    read_tables,
)
from mamtp.training.run import resolve_config

from mamtp_mj.config import ConfigError
from mamtp_mj.task import TaskConfig

ROOT = Path(__file__).resolve().parents[2]
TRAIN = ROOT / "configs" / "train"
FULL = Path(__file__).resolve().parent / "configs_977c9c0"  # the configs' full copies at 977c9c0
DEFAULTS = {"task": TaskConfig().to_dict(), "train": TRAIN_TABLE.to_dict(TrainConfig())}


def _one_line(exc: pytest.ExceptionInfo) -> str:
    text = str(exc.value)
    assert text and len(text.splitlines()) == 1, text
    return text


# ---- the shipped configs ----
def test_every_shipped_config_had_a_full_copy_and_the_history_ones_are_gone() -> None:
    assert sorted(p.name for p in TRAIN.glob("*.toml")) == sorted(p.name for p in FULL.glob("*"))
    assert not set(REMOVED_CONFIGS) & {p.name for p in TRAIN.glob("*.toml")}


@pytest.mark.parametrize("name", sorted(p.name for p in FULL.glob("*.toml")))
def test_a_shipped_config_loads_as_its_full_copy_did(name: str) -> None:
    task, cfg = load_config(TRAIN / name)
    assert (task, cfg) == load_config(FULL / name)
    assert task.to_dict() == load_config(FULL / name)[0].to_dict()  # every field, resolved


def _effective(tables: dict, table: str, key: str) -> object:
    return tables.get(table, {}).get(key, DEFAULTS[table][key])


@pytest.mark.parametrize("path", sorted(TRAIN.glob("*.toml")), ids=lambda p: p.name)
def test_a_variant_holds_only_what_it_changes_from_its_base(path: Path) -> None:
    raw = tomllib.loads(path.read_text())
    if "base" not in raw:
        return  # a base config: every value it sets is its own
    below = read_tables(path.parent / raw["base"])
    for table in ("task", "train"):
        for key, value in raw.get(table, {}).items():
            assert value != _effective(below, table, key), f"{path.name}: {table}.{key}"


@pytest.mark.parametrize(("variant", "base", "changes"), [
    ("3v3_dao_matd3_evalpick", "3v3_dao_matd3",
     {"dao_leader_pick": "evaluated", "lr_schedule": "linear"}),
    ("3v3_dao_matd3_steady", "3v3_dao_matd3",
     {"dao_leader_pick": "evaluated", "gamma": 0.99, "expl_noise_final": 0.3}),
    ("3v3_matd3_pick", "3v3_matd3",
     {"final_leader": "evaluated", "final_leader_episodes": 500, "final_leader_by": "score"}),
])
def test_the_beyond_the_paper_configs_are_their_base_with_the_measured_changes(
        variant: str, base: str, changes: dict) -> None:
    """docs/training.md measured these configs as ``--set`` changes of their base config: the
    file is that base and those changes, nothing else."""
    raw = tomllib.loads((TRAIN / f"{variant}.toml").read_text())
    assert raw == {"base": f"{base}.toml", "train": changes}
    task, cfg = load_config(TRAIN / f"{variant}.toml")
    base_task, base_cfg = load_config(TRAIN / f"{base}.toml")
    assert task == base_task and cfg == base_cfg.replace(**changes)


# ---- the mechanism ----
tables = st.dictionaries(st.sampled_from(["a", "b", "c", "d"]), st.integers(), max_size=4)


@given(lower=st.fixed_dictionaries({"task": tables, "train": tables}),
       upper=st.fixed_dictionaries({"task": tables, "train": tables}))
def test_merge_puts_each_table_of_the_file_over_its_base(lower: dict, upper: dict) -> None:
    merged = merge_tables(lower, upper)
    for name in ("task", "train"):
        assert set(merged[name]) == set(lower[name]) | set(upper[name])
        for key, value in merged[name].items():
            assert value == (upper[name][key] if key in upper[name] else lower[name][key])


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_a_base_chain_resolves_relative_to_each_file_not_the_working_directory(
        tmp_path: Path) -> None:
    _write(tmp_path / "a" / "root.toml", "[task]\nn_pursuers = 2\nn_evaders = 2\n"
           "[train]\nepisodes = 7\ngamma = 0.9\n")
    up = Path("..")  # each base one folder up from the file that names it
    _write(tmp_path / "a" / "b" / "mid.toml",
           f'base = "{(up / "root.toml").as_posix()}"\n[train]\ngamma = 0.8\n')
    top = _write(tmp_path / "c" / "top.toml", f'base = "{(up / "a" / "b" / "mid.toml").as_posix()}"'
                 "\n[task]\nrelative_speed = 0.9\n[train]\nbatch_size = 64\n")
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    cwd = Path.cwd()
    os.chdir(elsewhere)
    try:
        task, cfg = load_config(top)
    finally:
        os.chdir(cwd)
    assert task == TaskConfig(n_pursuers=2, n_evaders=2, relative_speed=0.9)
    assert (cfg.episodes, cfg.gamma, cfg.batch_size) == (7, 0.8, 64)
    assert cfg == TrainConfig(episodes=7, gamma=0.8, batch_size=64).resolved(task)


def test_task_overrides_apply_over_an_inherited_task(tmp_path: Path) -> None:
    """``mamtp train CFG --set FIELD=VALUE`` on a variant: the override over the merged task."""
    task, cfg = resolve_config(TRAIN / "3v3_fast.toml", {"relative_speed": 1.1})
    full_task, full_cfg = load_config(FULL / "3v3_fast.toml")
    assert task == full_task.replace(relative_speed=1.1) and cfg == full_cfg


@pytest.mark.parametrize(("files", "top", "message"), [
    ({"v.toml": 'base = "nope.toml"\n'}, "v.toml",
     "{d}/v.toml: base 'nope.toml' does not exist (no file {d}/nope.toml)"),
    ({"v.toml": 'base = "v.toml"\n'}, "v.toml", "{d}/v.toml: base cycle: v.toml -> v.toml"),
    ({"v.toml": 'base = "w.toml"\n', "w.toml": 'base = "v.toml"\n'}, "v.toml",
     "{d}/w.toml: base cycle: v.toml -> w.toml -> v.toml"),
    ({"v.toml": 'base = 3\n'}, "v.toml",
     "{d}/v.toml: base=3 is not allowed: the path of a training TOML, relative to this file"),
    ({"v.toml": 'base = "w.toml"\nseed = 3\n', "w.toml": ""}, "v.toml",
     "{d}/v.toml: unknown top-level key 'seed'; a training config has only a base and [task] "
     "and [train] tables"),
    ({"v.toml": 'base = "w.toml"\n', "w.toml": "[train]\ngama = 0.9\n"}, "v.toml",
     "{d}/w.toml: unknown train key 'gama'; known keys: " + ", ".join(TRAIN_TABLE.field_names)),
    ({"v.toml": 'base = "w.toml"\n', "w.toml": "[task]\nspeed = 0.9\n"}, "v.toml",
     "{d}/w.toml: unknown task key 'speed'; known keys: "),
    ({"v.toml": 'base = "w.toml"\n', "w.toml": "[train]\nn_step = 1\n"}, "v.toml",
     "{d}/w.toml: unknown train key 'n_step': the option was removed after its trial; commit "
     "977c9c0 is the last to have it (git checkout 977c9c0 reruns this config)"),
    ({"v.toml": 'base = "w.toml"\ntrain = 3\n', "w.toml": ""}, "v.toml",
     "{d}/v.toml: train must be a table ([train])"),
])
def test_a_bad_base_is_refused_in_one_line_naming_the_file(tmp_path: Path, files: dict,
                                                            top: str, message: str) -> None:
    for name, text in files.items():
        _write(tmp_path / name, text)
    with pytest.raises(ConfigError) as exc:  # a TrainConfigError, a TaskError for [task]
        load_config(tmp_path / top)
    line = _one_line(exc)
    expected = message.format(d=tmp_path)
    assert line.startswith(expected) if expected.endswith("known keys: ") else line == expected


@pytest.mark.parametrize("name", sorted(REMOVED_CONFIGS))
def test_a_removed_history_config_is_refused_in_one_line_naming_its_commit(name: str) -> None:
    with pytest.raises(TrainConfigError) as exc:
        load_config(TRAIN / name)
    commit = REMOVED_CONFIGS[name]
    assert _one_line(exc) == (
        f"training config {str(TRAIN / name)!r} does not exist: it was removed as history; "
        f"commit {commit} is the last to have it (git show {commit}:configs/train/{name})")
