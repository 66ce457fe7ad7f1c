"""Atomic writes: all or nothing, and the mode of an ordinary new file."""

from __future__ import annotations

import os
import stat

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mi_face.fileio import FILE_MODE, atomic_path, atomic_write_text, output_names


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


@settings(max_examples=200, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(st.text(min_size=0, max_size=12), min_size=1, max_size=6),
       st.sampled_from(["", ".png", ".jpg", ".tar.gz"]))
def test_output_names_never_leave_the_folder(tmp_path_factory, names, suffix):
    """Names made from hostile input file names ('..', '.', separators, control characters,
    repeats) are unique, visible, and join to a file inside the output folder."""
    out = tmp_path_factory.getbasetemp() / "out"
    safe = output_names([f"{n}{suffix}" for n in names])
    assert len(safe) == len(names) and len(set(safe)) == len(safe)
    for n in safe:
        assert n and not n.startswith(".") and "/" not in n and "\0" not in n
        assert (out / f"{n}.fit.json").resolve().parent == out.resolve()


def test_output_names_of_paths_in_two_folders():
    assert output_names(["da/x.png", "db/x.png"]) == ["x_0", "x_1"]
    assert output_names(["a/..png", "b/...png", "c/y.jpg"]) == ["image_0", "image_1", "y"]



def test_output_folders_that_are_links_or_hold_the_working_folder_are_refused(tmp_path,
                                                                             monkeypatch):
    """A link would be replaced by the folder (and a dangling one by a traceback), the working
    folder or a parent of it would be moved away from under the command (issue 45)."""
    from mi_face.errors import OutputError
    from mi_face.fileio import check_output_folder, check_results_folder

    real = tmp_path / "real"
    real.mkdir()
    (tmp_path / "link").symlink_to(real)
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    for name in ("link", "dangling"):
        with pytest.raises(OutputError, match="is a symbolic link"):
            check_output_folder(tmp_path / name, overwrite=True)
    monkeypatch.chdir(real)
    for target in (".", "..", str(tmp_path)):
        with pytest.raises(OutputError, match="the folder this command runs in"):
            check_output_folder(target, overwrite=True)
    (tmp_path / "file.json").write_text("{}")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        check_results_folder(tmp_path / "file.json")
    assert check_results_folder(tmp_path / "new" / "results").is_dir()  # created


def test_sigterm_interrupts_like_ctrl_c():
    import os
    import signal

    import pytest

    from mi_face.fileio import sigterm_interrupts

    before = signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt), sigterm_interrupts():
        os.kill(os.getpid(), signal.SIGTERM)
        for _ in range(10 ** 6):  # Python runs the handler between bytecodes
            pass
    assert signal.getsignal(signal.SIGTERM) == before


def test_unwritable_places_are_output_errors_before_work():
    """/proc passes access() for root but takes no files: one OutputError, never a
    FileNotFoundError traceback after the work (render -o /proc/x.png did that)."""
    from pathlib import Path

    import pytest

    from mi_face.errors import OutputError
    from mi_face.fileio import atomic_write_text, check_output_file

    if not Path("/proc/self").exists():
        pytest.skip("no /proc here")
    with pytest.raises(OutputError, match="cannot write"):
        check_output_file("/proc/x.png")
    with pytest.raises(OutputError, match="cannot write"):
        atomic_write_text("/proc/x.json", "{}")
