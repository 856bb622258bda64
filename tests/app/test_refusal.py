"""A refused command leaves nothing behind: the folders made for its outputs go again (empty
ones only), folders that were there stay, and success keeps everything."""

from __future__ import annotations

import pytest

from mamtp.cli import main
from mamtp.refusal import first_missing, no_new_folders_on_refusal, remove_empty_tree


class Refused(ValueError):
    pass


def test_first_missing_is_the_outermost_folder_not_there(tmp_path):
    assert first_missing(tmp_path) is None
    assert first_missing(tmp_path / "a" / "b" / "c.mp4") == tmp_path / "a"
    (tmp_path / "a").mkdir()
    assert first_missing(tmp_path / "a" / "b" / "c.mp4") == tmp_path / "a" / "b"


def test_remove_empty_tree_removes_empty_folders_and_keeps_files(tmp_path):
    (tmp_path / "r" / "empty" / "deeper").mkdir(parents=True)
    (tmp_path / "r" / "full").mkdir()
    (tmp_path / "r" / "full" / "x.txt").write_text("kept")
    remove_empty_tree(tmp_path / "r")
    assert sorted(p.relative_to(tmp_path).as_posix() for p in tmp_path.rglob("*")) == [
        "r", "r/full", "r/full/x.txt"]
    remove_empty_tree(tmp_path / "not-there")  # nothing to do


def test_folders_made_before_a_refusal_are_removed(tmp_path):
    out = tmp_path / "a" / "b"
    with pytest.raises(Refused), no_new_folders_on_refusal([out], (Refused,)):
        out.mkdir(parents=True)
        raise Refused("bad input")
    assert list(tmp_path.iterdir()) == []


def test_success_another_error_and_a_folder_that_was_there_keep_their_folders(tmp_path):
    with no_new_folders_on_refusal([tmp_path / "ok"], (Refused,)):
        (tmp_path / "ok").mkdir()
    with pytest.raises(KeyError), no_new_folders_on_refusal([tmp_path / "crash"], (Refused,)):
        (tmp_path / "crash").mkdir()
        raise KeyError("not a refusal")
    (tmp_path / "there").mkdir()
    with pytest.raises(Refused), no_new_folders_on_refusal([tmp_path / "there"], (Refused,)):
        (tmp_path / "there" / "sub").mkdir()
        raise Refused("bad input")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["crash", "ok", "there"]


def test_experiment_without_stable_baselines3_writes_nothing(tmp_path, capsys, monkeypatch):
    """The missing extra is found before the output folder or any sweep.toml is written."""
    monkeypatch.setattr("mamtp.experiments.run.missing_for",
                        lambda names: ("the PPO learner needs stable_baselines3: pip install -e .[sb3]"
                                       if "ppo" in names else None))
    out = tmp_path / "exp"
    assert main(["experiment", "fig9", "--profile", "smoke", "--out", str(out)]) == 2
    assert "pip install -e .[sb3]" in capsys.readouterr().err
    assert not out.exists()
