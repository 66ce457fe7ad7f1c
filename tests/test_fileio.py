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


# -- the folder-level commit -----------------------------------------------------------------
from mi_face.errors import OutputError  # noqa: E402
from mi_face.fileio import check_output_file, folder_lock, output_folder  # noqa: E402


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_output_folder_appears_whole(tmp_path):
    target = tmp_path / "fit_out"
    with output_folder(target) as tmp:
        (tmp / "a.json").write_text("1")
        assert not target.exists()  # nothing visible before the end
    assert _names(target) == ["a.json"] and _names(tmp_path) == ["fit_out"]


def test_interrupted_run_leaves_the_earlier_output_and_no_temporary(tmp_path):
    target = tmp_path / "fit_out"
    target.mkdir()
    (target / "old.json").write_text("old")
    with pytest.raises(KeyboardInterrupt), output_folder(target, overwrite=True) as tmp:
        (tmp / "new.json").write_text("new")
        raise KeyboardInterrupt
    assert _names(target) == ["old.json"] and _names(tmp_path) == ["fit_out"]


def test_a_folder_with_files_is_refused_unless_overwrite(tmp_path):
    target = tmp_path / "fit_out"
    target.mkdir()
    (target / "a.json").write_text("old")
    (target / "b.png").write_text("old")
    with pytest.raises(OutputError, match="already holds files.*--overwrite"):
        with output_folder(target):
            pass
    with output_folder(target, overwrite=True) as tmp:
        (tmp / "a.json").write_text("new")
    assert _names(target) == ["a.json"] and (target / "a.json").read_text() == "new"


def test_a_second_writer_fails_at_once(tmp_path):
    target = tmp_path / "fit_out"
    with output_folder(target):
        with pytest.raises(OutputError, match="being written by another"):
            with output_folder(target):
                pass
    with folder_lock(target):  # released: free again
        pass
    assert _names(tmp_path) == ["fit_out"]  # the first run's (empty) output, no lock file


def test_temporaries_of_a_killed_run_are_removed_by_the_next(tmp_path):
    target = tmp_path / "fit_out"
    (tmp_path / ".fit_out.tmp-abc").mkdir()
    (tmp_path / ".fit_out.tmp-abc" / "half.ply").write_text("x")
    with output_folder(target) as tmp:
        (tmp / "a.json").write_text("1")
    assert _names(tmp_path) == ["fit_out"]


def test_unusable_targets(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(OutputError, match="is a file"):
        with output_folder(f):
            pass
    with pytest.raises(OutputError, match="cannot"):
        with output_folder("/proc/mi_face_out"):
            pass
    with pytest.raises(OutputError, match="exists; pass --overwrite"):
        check_output_file(f)
    assert check_output_file(f, overwrite=True) == f
    with pytest.raises(OutputError, match="is a folder"):
        check_output_file(tmp_path)
