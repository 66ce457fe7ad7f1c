"""Atomic writes: all or nothing, and the mode of an ordinary new file."""

from __future__ import annotations

import os
import stat

import pytest

from mi_face.fileio import FILE_MODE, atomic_path, atomic_write_text


def test_written_file_has_the_mode_of_a_new_file(tmp_path):
    target = tmp_path / "out" / "result.json"
    atomic_write_text(target, "{}")
    assert target.read_text() == "{}"
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(target.stat().st_mode) == FILE_MODE == 0o666 & ~umask
    assert [p.name for p in target.parent.iterdir()] == ["result.json"]


def test_failed_write_leaves_the_target_and_no_temporary(tmp_path):
    target = tmp_path / "result.txt"
    target.write_text("old")
    with pytest.raises(RuntimeError), atomic_path(target) as tmp:
        assert tmp.suffix == ".txt"
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["result.txt"]
