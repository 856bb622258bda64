"""The task config: defaults, team-size rules, validation, TOML presets and --set overrides."""

from __future__ import annotations

import math
import tomllib

import pytest
from hypothesis import given
from hypothesis import strategies as st

from mamtp_mj.task import (
    FIELD_NAMES,
    TASK_TABLE,
    Allocation,
    EvaderPath,
    TaskConfig,
    TaskError,
    list_presets,
    load_task,
    parse_overrides,
    preset_path,
    task_from_dict,
    task_to_toml,
)

INT_FIELDS = sorted(n for n, k in TASK_TABLE.kinds.items() if k.base is int)
FLOAT_FIELDS = sorted(n for n, k in TASK_TABLE.kinds.items() if k.base is float)


def test_default_is_the_papers_3v3_repulsive_policy3_in_si_units():
    t = TaskConfig()
    assert (t.n_pursuers, t.n_evaders, t.evader_path, t.allocation) == (3, 3, "repulsive", "policy3")
    assert t.relative_speed == 1.0 and t.max_steps == 500 and t.reassign_every == 10
    # docs/design.md §2: the paper's Section 5.1 lengths are fractions of R = 5 m
    assert t.capture_radius == pytest.approx(0.07 * 5) and t.body_diameter == pytest.approx(0.04 * 5)
    assert t.avoid_radius == pytest.approx(0.14 * 5) and t.apf_gamma == 0.5
    assert t.pursuer_speed * t.dt == pytest.approx(0.116)
    assert t.max_turn_per_step == pytest.approx(math.pi / 10)
    assert t.obs_dim == 12 and t.evader_speed == pytest.approx(1.16)


def test_large_teams_get_the_section_5_1_changes_unless_given():
    t = TaskConfig(n_pursuers=7, n_evaders=7)
    assert (t.max_steps, t.avoid_radius, t.apf_gamma) == (1000, 0.5, 0.1)
    assert TaskConfig(n_pursuers=7, n_evaders=7, avoid_radius=0.7).avoid_radius == 0.7
    # changing the team size re-resolves fields left at their default
    assert TaskConfig().replace(n_pursuers=9).max_steps == 1000
    assert TaskConfig(max_steps=200).replace(n_pursuers=9).max_steps == 200


def test_policy3_no_keeps_the_small_team_collision_parameters_unless_given():
    no = TaskConfig(n_pursuers=9, n_evaders=9, allocation="policy3-no")
    assert (no.max_steps, no.avoid_radius, no.apf_gamma) == (1000, 0.7, 0.5)
    assert TaskConfig(allocation="policy3-no") == TaskConfig(allocation="policy3-no", avoid_radius=0.7)
    assert TaskConfig(n_pursuers=9, allocation="policy3-no", avoid_radius=0.5).avoid_radius == 0.5
    # the defaults follow the allocation when it changes, as they follow the team size
    assert no.replace(allocation="policy3-sample").avoid_radius == 0.5
    assert TaskConfig(n_pursuers=9, allocation="policy3-sample").replace(
        allocation="policy3-no").apf_gamma == 0.5


@pytest.mark.parametrize(("field", "value", "message"), [
    ("n_pursuers", 0, "n_pursuers=0"),
    ("n_evaders", -1, "n_evaders=-1"),
    ("pursuer_speed", 0.0, "pursuer_speed=0.0"),
    ("pursuer_speed", -1.0, "must be positive"),
    ("relative_speed", 0.0, "(0, 3]"),
    ("relative_speed", 3.5, "(0, 3]"),
    ("allocation", "policy4", "policy3-sample"),
    ("evader_path", "spiral", "'spiral'"),
    ("capture_radius", 5.0, "smaller than arena_radius"),
    ("dt", math.nan, "NaN"),
    ("arena_radius", math.inf, "infinity"),
    ("apf", "maybe", "true or false"),
    ("n_pursuers", 2.5, "integer"),
])
def test_bad_values_are_rejected_with_one_line_naming_field_and_value(field, value, message):
    with pytest.raises(TaskError) as err:
        task_from_dict({field: value})
    text = str(err.value)
    assert "\n" not in text and field in text and message in text


def test_unknown_key_in_toml_is_rejected(tmp_path):
    path = tmp_path / "t.toml"
    path.write_text("n_pursuers = 3\nrelative_sped = 0.9\n")
    with pytest.raises(TaskError, match="unknown task key 'relative_sped'"):
        load_task(path)


def test_overrides_and_toml_round_trip(tmp_path):
    task = load_task(None, ["relative_speed=0.9", "evader_path=circle", "apf=off", "n_pursuers=4"])
    assert (task.relative_speed, task.evader_path, task.apf, task.n_pursuers) == (0.9, "circle",
                                                                                 False, 4)
    path = tmp_path / "task.toml"
    path.write_text(task_to_toml(task))
    assert load_task(path) == task
    with pytest.raises(TaskError, match="FIELD=VALUE"):
        parse_overrides(["relative_speed"])
    with pytest.raises(TaskError, match="unknown task key 'speed'"):
        parse_overrides(["speed=1"])


def test_every_preset_loads_and_names_its_setting():
    from mamtp.studies.make_presets import PRESETS

    names = list_presets()
    assert names == sorted(PRESETS)  # the generator's presets, no other
    for name in names:
        task = load_task(name)
        if name[0].isdigit():
            assert name.startswith(f"{task.n_pursuers}v{task.n_evaders}_{task.evader_path}")
    no = load_task("9v9_repulsive_v0.8_policy3-no")
    assert no.avoid_radius == 0.7 and no.apf_gamma == 0.5 and no.allocation == "policy3-no"
    with pytest.raises(TaskError, match="does not exist"):
        load_task("no_such_preset")


def test_the_generator_writes_the_shipped_presets_byte_for_byte(tmp_path):
    from mamtp.studies.make_presets import main

    main(tmp_path)
    for name in list_presets():
        assert (tmp_path / f"{name}.toml").read_text() == preset_path(name).read_text(), name
    assert sorted(p.stem for p in tmp_path.glob("*.toml")) == list_presets()


# ---- the validation's properties (one mechanism with training's, mamtp_mj.config) ----
def _one_line(err: pytest.ExceptionInfo) -> str:
    text = str(err.value)
    assert text and len(text.splitlines()) == 1, text
    return text


@given(st.text(min_size=1).filter(lambda k: k not in FIELD_NAMES))
def test_any_unknown_key_is_refused_with_one_line_naming_it(key):
    with pytest.raises(TaskError) as err:
        task_from_dict({"n_pursuers": 3, key: 0.5})
    assert f"unknown task key {key!r}" in _one_line(err)


@given(st.from_regex(r"[a-z_][a-z0-9_]{0,20}", fullmatch=True).filter(lambda k: k not in FIELD_NAMES))
def test_any_unknown_set_key_is_refused_with_one_line_naming_it(key):
    with pytest.raises(TaskError) as err:
        parse_overrides([f"{key}=1"])
    assert f"--set: unknown task key {key!r}" in _one_line(err)


@given(st.sampled_from(INT_FIELDS), st.booleans())
def test_a_bool_for_an_int_field_is_refused(field, value):
    with pytest.raises(TaskError) as err:
        task_from_dict({field: value})
    assert _one_line(err) == f"task field {field}={value!r} is not allowed: must be an integer"


@given(st.sampled_from(FLOAT_FIELDS), st.booleans())
def test_a_bool_for_a_float_field_is_refused(field, value):
    with pytest.raises(TaskError) as err:
        task_from_dict({field: value})
    assert _one_line(err) == f"task field {field}={value!r} is not allowed: must be a number"


@pytest.mark.parametrize("field", [n for n in FLOAT_FIELDS if TASK_TABLE.defaults[n] is not None
                                   and float(TASK_TABLE.defaults[n]).is_integer()])
def test_an_int_is_accepted_for_a_float_field_and_stored_as_a_float(field):
    default = TaskConfig()
    value = int(getattr(default, field))
    task = task_from_dict({field: value})
    assert task == default and type(getattr(task, field)) is float
    assert type(getattr(TaskConfig(**{field: value}), field)) is float  # direct construction too


@given(st.integers(1, 3))
def test_int_relative_speeds_from_toml_and_set(speed):
    task = load_task(None, [f"relative_speed={speed}"])
    assert task.relative_speed == speed and type(task.relative_speed) is float


@pytest.mark.parametrize(("field", "value"), [(f, v) for f, e in (("evader_path", EvaderPath),
                                                                   ("allocation", Allocation))
                                              for v in e])
def test_every_enum_value_round_trips_through_toml_as_a_plain_string(field, value, tmp_path):
    task = task_from_dict({field: value.value})  # TOML and --set give plain strings
    assert getattr(task, field) is value and task == TaskConfig(**{field: value})
    assert type(task.to_dict()[field]) is str and task.to_dict()[field] == value.value
    text = task_to_toml(task)
    assert f'{field} = "{value.value}"' in text  # what older code reads
    assert type(tomllib.loads(text)[field]) is str
    path = tmp_path / "t.toml"
    path.write_text(text)
    back = load_task(path)
    assert back == task and getattr(back, field) is value
    assert load_task(None, [f"{field}={value.value}"]) == task


@given(st.sampled_from(["evader_path", "allocation"]), st.text())
def test_a_string_outside_the_enum_is_refused_listing_the_values(field, value):
    enum = EvaderPath if field == "evader_path" else Allocation
    if value in {e.value for e in enum}:
        return
    with pytest.raises(TaskError) as err:
        task_from_dict({field: value})
    assert _one_line(err) == (f"task field {field}={value!r} is not allowed: "
                              f"one of {[e.value for e in enum]}")


def test_the_error_form_is_kept():
    with pytest.raises(TaskError) as err:
        task_from_dict({"relative_speed": 5})
    assert _one_line(err) == "task field relative_speed=5.0 is not allowed: must be in (0, 3]"
    with pytest.raises(TaskError) as err:
        TaskConfig(arena_radius="big")  # a type error before the team-size defaults use it
    assert _one_line(err) == "task field arena_radius='big' is not allowed: must be a number"
