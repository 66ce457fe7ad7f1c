"""Where mi_face finds shared data and keeps its caches."""

from __future__ import annotations

import os
from pathlib import Path


def shared_data_dir() -> Path | None:
    """The shared data folder: $MI_FACE_DATA, else ../shared/data beside the checkout or the
    working directory, when it exists; None otherwise (tests then skip with a reason)."""
    env = os.environ.get("MI_FACE_DATA")
    if env:
        p = Path(env)
        return p if p.is_dir() else None
    here = Path(__file__).resolve().parent.parent
    for base in (here, Path.cwd()):
        p = base.parent / "shared" / "data"
        if p.is_dir():
            return p
    return None


def envmap_files() -> list[Path]:
    """The CC0 HDR maps of the shared data (`envmaps/*.hdr`), sorted; [] without the data."""
    data = shared_data_dir()
    return sorted((data / "envmaps").glob("*.hdr")) if data else []


def cache_dir() -> Path:
    """$MI_FACE_CACHE, else $XDG_CACHE_HOME/mi_face, else ~/.cache/mi_face; a path there that
    is not a folder is one ConfigError (every cache writer would fail on it)."""
    env = os.environ.get("MI_FACE_CACHE")
    path = Path(env) if env else \
        Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "mi_face"
    if path.exists() and not path.is_dir():
        from .errors import ConfigError

        source = "MI_FACE_CACHE" if env else "XDG_CACHE_HOME or the home folder"
        raise ConfigError(f"the cache folder {path} (from {source}) is a file; point "
                          "MI_FACE_CACHE at a folder")
    return path
