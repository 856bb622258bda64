"""The scripted baselines: one list of names (``Baseline``), one registry entry for each, and an
unknown name refused in one line where the names are defined."""

from __future__ import annotations

import pytest

from mamtp.sweep import spec
from mamtp_mj.evaluation.scripted import SCRIPTED, Baseline, scripted_entry, scripted_policy
from mamtp_mj.task import TaskConfig


def test_every_baseline_has_exactly_one_registry_entry():
    assert set(SCRIPTED) == set(Baseline)


def test_the_sweep_names_its_baselines_with_the_same_enum():
    assert spec.Baseline is Baseline


@pytest.mark.parametrize("name", list(Baseline))
def test_a_name_and_its_enum_member_give_the_same_entry(name):
    assert scripted_entry(name.value) is scripted_entry(name) is SCRIPTED[name]


@pytest.mark.parametrize("name", ["ppo", "Pursuit", "", "pn "])
def test_an_unknown_baseline_is_one_line_naming_it(name):
    with pytest.raises(ValueError, match="unknown scripted policy") as info:
        scripted_policy(name, TaskConfig())
    assert repr(name) in str(info.value) and "\n" not in str(info.value)


def test_a_baseline_without_a_registry_entry_is_refused(monkeypatch):
    monkeypatch.delitem(SCRIPTED, Baseline.ENCIRCLE)
    expected = r"unknown scripted policy 'encircle'; expected one of \['pursuit', 'pn'\]"
    with pytest.raises(ValueError, match=expected):
        scripted_entry("encircle")


def test_a_sweep_refuses_an_unknown_baseline_in_one_line(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text('[sweep]\nname = "s"\nbaselines = ["pursuit", "nope"]\n[[cells]]\nid = "a"\n')
    with pytest.raises(spec.SweepError) as info:
        spec.load_sweep(path)
    assert "sweep.baselines" in str(info.value) and "nope" in str(info.value)
    assert "\n" not in str(info.value)
