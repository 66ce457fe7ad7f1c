"""Atomic writing: files and whole output folders appear complete or not at all.

- `atomic_path`: every writer writes a temporary file beside the target, then renames it.
- `output_folder`: a folder-level commit (docs/robustness.md). A run's outputs are written into
  a hidden temporary folder beside the target and moved into place when the run ends, so an
  interrupted run leaves the target as it was; a non-empty target is refused unless replacing
  it was asked for; the target is locked while a run writes it (a second run into the same
  folder fails at once); temporaries that a killed run left behind are removed by the next.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path

from .errors import OutputError

# mkstemp creates its file readable by the owner only; a finished output gets the mode any new
# file gets (0o666 under the process' umask), read once here since reading it means setting it.
_UMASK = os.umask(0)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK


def output_names(paths) -> list[str]:
    """One file name stem per input path, safe to join to an output folder and unique among
    them: the path's stem with what could leave the folder or hide the file (separators,
    leading dots, an empty or dot-only stem, control characters) replaced, and `_K` (its
    position) added where two inputs share a stem (`da/x.png`, `db/x.png`)."""
    names = []
    for p in paths:
        stem = Path(os.fsdecode(p)).stem
        safe = "".join(c if c.isprintable() and c not in "/\\" else "_" for c in stem)
        names.append(safe.lstrip(".") or "image")
    taken = {n for n in names if names.count(n) == 1}
    out = []
    for i, n in enumerate(names):
        if names.count(n) > 1:
            candidate = f"{n}_{i}"
            while candidate in taken:  # an input already named like the suffixed one
                candidate += "_"
            n = candidate
            taken.add(n)
        out.append(n)
    return out


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path with the same suffix as `path`; rename it onto `path` on success.

    The suffix is kept so that writers which pick a format from the extension (numpy, trimesh,
    mi.Bitmap) still do; on any error the temporary file is removed and `path` is untouched.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.stem}.",
                                   suffix=path.suffix)
    except OSError as e:
        raise OutputError(f"cannot write {path}: {e.strerror}") from None
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def _lock_path(target: Path) -> Path:
    return target.parent / f".{target.name}.lock"


@contextlib.contextmanager
def folder_lock(target: str | os.PathLike) -> Iterator[None]:
    """Hold an exclusive lock on the output `target` (a hidden lock file beside it), or fail
    at once with `OutputError` when another process holds it."""
    target = Path(target)
    path = _lock_path(target)
    while True:
        try:
            fd = os.open(path, os.O_CREAT | os.O_RDWR, FILE_MODE)
        except OSError as e:
            raise OutputError(f"cannot write to {target.parent}: {e.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise OutputError(f"{target} is being written by another mi-face process; wait for "
                              "it to finish or choose another output") from None
        # The holder before us may have removed the file after we opened it: then we hold a
        # lock on a name no one else sees, and try again on the current file.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        yield
    finally:
        path.unlink(missing_ok=True)
        os.close(fd)


def _stale_temporaries(target: Path) -> list[Path]:
    return [p for p in target.parent.glob(f".{target.name}.tmp-*")] + \
        [p for p in target.parent.glob(f".{target.name}.old-*")]


def check_output_folder(target: str | os.PathLike, overwrite: bool = False) -> Path:
    """Refuse, before any work, an output folder that cannot be written or that holds files
    (unless `overwrite`); creates its parent. Returns the target as a Path."""
    target = Path(target)
    if target.is_symlink():  # replacing the folder as a whole would replace the link
        raise OutputError(f"{target} is a symbolic link; give the folder it points to "
                          f"({os.path.realpath(target)}) or another name")
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target} is a file, not a folder; choose a folder for the outputs")
    here = Path.cwd().resolve()
    if target.resolve() in (here, *here.parents):
        raise OutputError(f"{target} is the folder this command runs in (or holds it); choose "
                          "a folder for the outputs")
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise OutputError(f"{target} already holds files (an earlier run?); pass --overwrite "
                          "to replace them, or choose another folder")
    writable_parent(target)
    return target


def check_results_folder(target: str | os.PathLike) -> Path:
    """A folder that collects results beside others (`bench ... -o`): created if needed, one
    `OutputError` before any work when it is a file or cannot be written."""
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target} is a file, not a folder; choose a folder for the results")
    writable_parent(target / "results.json")
    return target


def writable_parent(path: Path) -> None:
    """Create the folder of `path` if needed; one `OutputError` when it cannot be written."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create {path.parent}: {e.strerror}") from None
    if not os.access(path.parent, os.W_OK | os.X_OK):
        raise OutputError(f"cannot write to {path.parent}: permission denied")
    # access() answers for permissions only (root passes it for /proc, a read-only mount
    # passes it too): a file actually made there is the proof
    try:
        fd, probe = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.probe-")
    except OSError as e:
        raise OutputError(f"cannot write to {path.parent}: {e.strerror}") from None
    os.close(fd)
    os.unlink(probe)


@contextlib.contextmanager
def output_folder(target: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield an empty temporary folder for a run's outputs; on success it replaces `target`
    as a whole (see the module docstring). Checks and locks `target` on entry, so call it
    before the work whose outputs it will hold."""
    target = check_output_folder(target, overwrite)
    with folder_lock(target):
        # again under the lock: a run that held it until just now may have filled the target
        check_output_folder(target, overwrite)
        for stale in _stale_temporaries(target):  # left by a killed run; we hold the lock
            shutil.rmtree(stale, ignore_errors=True)
        try:
            tmp = Path(tempfile.mkdtemp(dir=target.parent, prefix=f".{target.name}.tmp-"))
        except OSError as e:
            raise OutputError(f"cannot write to {target.parent}: {e.strerror}") from None
        try:
            yield tmp
            os.chmod(tmp, 0o777 & ~_UMASK)
            if target.exists():
                old = target.parent / f".{target.name}.old-{os.getpid()}"
                os.rename(target, old)
                os.rename(tmp, target)
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.rename(tmp, target)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise


def check_output_file(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Refuse, before any work, an output file that exists (unless `overwrite`), names a
    folder, or whose folder cannot be written."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path} is a folder; give a file name for the output")
    if path.exists() and not overwrite:
        raise OutputError(f"{path} exists; pass --overwrite to replace it")
    writable_parent(path)
    return path


@contextlib.contextmanager
def sigterm_interrupts() -> Iterator[None]:
    """SIGTERM (a batch system's stop, `kill`) raises KeyboardInterrupt in the main thread
    while the block runs, so a long job stops as on Ctrl-C: keeping what it finished."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, interrupt)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, old)
