"""The atomic write at the bottom of the tree: one helper, used by the controllers' compiled
libraries and, through ``mamtp_mj.files``, by every other layer."""

from __future__ import annotations

import stat

import pytest
from mamtp.controllers import atomic, tracking

from mamtp_mj import files


def test_one_helper_for_every_layer():
    assert files.atomic_output is atomic.atomic_output is tracking.atomic_output


def test_a_write_replaces_the_target_keeping_the_suffix_and_setting_the_mode(tmp_path):
    target = tmp_path / "sub" / "lib.so"
    with atomic.atomic_output(target, mode=0o755) as tmp:
        assert tmp.parent == target.parent and tmp.name.endswith(".so") and tmp != target
        tmp.write_bytes(b"new")
        assert not target.exists()  # nothing at the target until the write is complete
    assert target.read_bytes() == b"new"
    assert stat.S_IMODE(target.stat().st_mode) == 0o755
    assert sorted(p.name for p in target.parent.iterdir()) == ["lib.so"]


def test_a_failed_write_leaves_the_target_as_it_was_and_no_temporary_file(tmp_path):
    target = tmp_path / "x.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic.atomic_output(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("crash")
    assert target.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == ["x.txt"]
