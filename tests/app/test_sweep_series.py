"""The sweep format's additions for the experiments: a base training TOML, [[series]] crossed
with the grid, joined grid keys, per-series baselines, the PPO learner, and units whose
training finished are not trained again. No Ray here: units run in this process."""

from __future__ import annotations

import json
import tomllib

import pytest

from mamtp.sweep.driver import units_of
from mamtp.sweep.spec import Learner, SweepError, build_sweep, changed_cells
from mamtp.sweep.unit import train_cell

SERIES_SWEEP = """
[sweep]
name = "series"
base = "configs/train/3v3_matd3.toml"
seeds = [0]
evaluate = ["2d", "3d"]
episodes_2d = 2
episodes_3d = 1
sensors = "ideal"
evaluate_best = false

[task]
max_steps = 12

[train]
episodes = 4
batch_size = 32
replay_size = 300
hidden = [16]
num_envs = 2
warmup_steps = 16
eval_every = 4
eval_episodes = 2

[ppo]
timesteps = 48
n_steps = 16
batch_size = 16
envs = 1

[grid]
"task.n_pursuers+task.n_evaders" = [2, 4]

[[series]]
name = "p1"
"task.allocation" = "policy1"

[[series]]
name = "shipped"
base = "configs/train/3v3_dao_matd3_pn.toml"
baselines = ["pursuit"]

[[series]]
name = "ppo"
learner = "ppo"
"""


def sweep_of(text: str = SERIES_SWEEP, overrides: tuple[str, ...] = ()):
    return build_sweep(tomllib.loads(text), overrides=overrides)


def test_series_cross_the_grid_over_their_own_base():
    cells = {c.id: c for c in sweep_of().cells}
    assert list(cells) == [f"{s},n_pursuers={n},n_evaders={n}" for s in ("p1", "shipped", "ppo")
                           for n in (2, 4)]
    p1, shipped = cells["p1,n_pursuers=4,n_evaders=4"], cells["shipped,n_pursuers=4,n_evaders=4"]
    assert (p1.task.n_pursuers, p1.task.n_evaders, p1.task.allocation) == (4, 4, "policy1")
    assert p1.train.actor_lr == 1e-4 and not p1.train.pn_prior  # configs/train/3v3_matd3.toml
    assert shipped.train.pn_prior and shipped.task.observe_rates and shipped.train.actor_lr == 1e-4
    assert p1.task.max_steps == shipped.task.max_steps == 12  # the file's [task] over either base
    assert p1.train.episodes == shipped.train.episodes == 4
    assert shipped.baselines == ("pursuit",) and p1.baselines is None
    ppo = cells["ppo,n_pursuers=2,n_evaders=2"]
    assert ppo.learner is Learner.PPO and ppo.ppo.timesteps == 48 and ppo.series == "ppo"
    units = {u.cell: u for u in units_of(sweep_of(), "out")}
    assert units["shipped,n_pursuers=2,n_evaders=2"].settings["baselines"] == ["pursuit"]
    assert units["ppo,n_pursuers=2,n_evaders=2"].learner == "ppo"


@pytest.mark.parametrize(("edit", "needle"), [
    (('name = "p1"', 'name = "P 1"'), "a name of lower-case letters"),
    (('learner = "ppo"', 'learner = "sac"'), "one of matd3, ppo"),
    (('baselines = ["pursuit"]', 'baselines = ["greedy"]'), "a list of pursuit, pn"),
    (('"task.allocation" = "policy1"', '"task.bogus" = 1'), "unknown task field 'bogus'"),
    (('"task.allocation" = "policy1"', '"train.n_step" = 3'),
     "series.p1 key 'train.n_step': the option was removed after its trial; commit 977c9c0 is "
     "the last to have it (git checkout 977c9c0 reruns it)"),
    (('name = "shipped"', 'name = "p1"'), "distinct series names"),
    (('base = "configs/train/3v3_dao_matd3_pn.toml"', 'base = "configs/train/none"'),
     "sweep base 'configs/train/none' does not exist"),
    (('"task.n_pursuers+task.n_evaders"', '"task.n_pursuers+task.n_pursuers"'),
     "set by another grid key"),
    (("timesteps = 48", "timesteps = 0"), "ppo field timesteps=0"),
    (('"task.allocation" = "policy1"', '"task.allocation" = "policy9"'), "allocation='policy9'"),
])
def test_a_bad_series_or_ppo_table_is_one_line(edit, needle):
    old, new = edit
    assert old in SERIES_SWEEP
    with pytest.raises(SweepError) as err:
        sweep_of(SERIES_SWEEP.replace(old, new))
    assert needle in str(err.value) and "\n" not in str(err.value)


def test_set_refuses_what_a_series_or_the_grid_sets_and_takes_ppo_fields():
    with pytest.raises(SweepError, match="the series p1 sets task.allocation"):
        sweep_of(overrides=("task.allocation=policy2",))
    with pytest.raises(SweepError, match="the grid sets task.n_evaders"):
        sweep_of(overrides=("task.n_evaders=3",))
    assert sweep_of(overrides=("ppo.timesteps=96",)).cells[-1].ppo.timesteps == 96


def test_a_changed_ppo_table_is_a_changed_cell_and_an_older_record_is_not():
    old = sweep_of().to_dict()
    assert changed_cells(old, sweep_of()) == []
    changes = changed_cells(old, sweep_of(overrides=("ppo.timesteps=96",)))
    assert changes and all(c.startswith("cell ppo,") and "ppo.timesteps" in c for c in changes)
    for key in ("evaluate_best", "snapshots", "base"):  # a sweep.toml written before these keys
        old["sweep"].pop(key)
    old["sweep"]["evaluate_best"] = True
    assert changed_cells(old, sweep_of()) == ["sweep.evaluate_best: True -> False"]


def test_a_field_added_since_a_cell_was_recorded_is_a_change_only_off_its_default():
    """A sweep.toml written before a task/train field existed resumes while the new field keeps
    its default; the field at another value is a changed cell."""
    old = sweep_of().to_dict()
    plain = [c for c in old["resolved"] if not c["task"]["observe_rates"]]
    assert plain and len(plain) < len(old["resolved"])  # the shipped series observes rates
    for cell in old["resolved"]:
        cell["train"].pop("final_leader_episodes")
        cell["task"].pop("observe_rates")
    shipped = [c["id"] for c in old["resolved"] if c not in plain]
    assert changed_cells(old, sweep_of()) == [
        f"cell {cid}: task.observe_rates: False -> True" for cid in shipped]



def test_a_cell_recorded_with_a_since_removed_option_off_is_unchanged_and_on_is_refused():
    """The committed sweep.toml files (results/experiments/sweeps) hold the options retired
    since (mamtp.training.config.REMOVED_OPTIONS) at their off values: those cells are unchanged; a
    cell that had one on is refused in one line naming the option's last commit."""
    from mamtp.training.config import REMOVED_OPTIONS, TrainConfigError

    old = sweep_of().to_dict()
    for cell in old["resolved"]:
        cell["train"].update({key: removed.off for key, removed in REMOVED_OPTIONS.items()})
    assert changed_cells(old, sweep_of()) == []
    old["resolved"][0]["train"]["n_step"] = 3
    with pytest.raises(TrainConfigError) as err:
        changed_cells(old, sweep_of())
    message = str(err.value)
    assert "n_step=3" in message and REMOVED_OPTIONS["n_step"].commit in message
    assert "\n" not in message

@pytest.mark.slow
def test_a_finished_run_is_not_trained_again(tmp_path, monkeypatch):
    unit = units_of(sweep_of(), tmp_path)[0]
    unit.run_dir.mkdir(parents=True)
    (unit.run_dir / "policy.pt").write_bytes(b"")
    (unit.run_dir / "run.json").write_text(json.dumps({"episodes": 4, "wall_s": 1.0}))

    def no_training(*args, **kwargs):
        raise AssertionError("trained again")

    monkeypatch.setattr("mamtp.training.run.train", no_training)
    assert train_cell([unit]) == [{"episodes": 4, "wall_s": 1.0}]
    (unit.run_dir / "run.json").write_text(json.dumps({"episodes": 2}))  # stopped short: trains
    with pytest.raises(AssertionError, match="trained again"):
        train_cell([unit])


@pytest.mark.slow
@pytest.mark.mujoco
def test_a_ppo_unit_trains_and_is_evaluated_in_2d_and_mujoco(tmp_path):
    pytest.importorskip("stable_baselines3")
    pytest.importorskip("supersuit")
    from mamtp.sweep.unit import finished_run, run_cell

    unit = next(u for u in units_of(sweep_of(), tmp_path) if u.learner == "ppo")
    row = run_cell([unit])[0]
    assert row["status"] == "done", row["error"]
    assert set(row["eval"]) == {"2d", "3d"} and row["eval"]["3d"]["episodes"] == 1
    assert row["eval_best"] == {} and row["train"]["timesteps"] >= 48
    assert {"ppo_shared.zip", "ppo.toml", "run.json"} <= set(row["files"])
    assert finished_run(unit)["timesteps"] == row["train"]["timesteps"]  # a rerun evaluates only


def test_every_scripted_baseline_runs_on_the_cells_episodes_with_its_rates(tmp_path):
    from mamtp.sweep.unit import baselines

    text = SERIES_SWEEP.replace('baselines = ["pursuit"]', 'baselines = ["pursuit", "pn", "encircle"]')
    text = text.replace('evaluate = ["2d", "3d"]', 'evaluate = ["2d"]')
    unit = next(u for u in units_of(sweep_of(text), tmp_path) if u.cell.startswith("shipped"))
    out = baselines(unit)
    assert set(out) == {"pursuit", "pn", "encircle"}
    for name in ("pn", "encircle"):  # they read the rate entries
        assert out[name]["2d"]["task"]["observe_rates"] is True
        assert out[name]["2d"]["seed"] == out["pursuit"]["2d"]["seed"]
    assert out["encircle"]["2d"]["policy"] == "scripted encircle"


def test_a_sweep_recorded_before_the_safety_key_was_flown_without_the_layer():
    """A sweep.toml without ``safety`` was flown with ``off``: resuming it with the default
    ``cbf100`` is a change; recorded with the key, the same sweep is unchanged."""
    old = sweep_of().to_dict()
    assert old["sweep"]["safety"] == "cbf100" and changed_cells(old, sweep_of()) == []
    old["sweep"].pop("safety")
    assert changed_cells(old, sweep_of()) == ["sweep.safety: 'off' -> 'cbf100'"]
