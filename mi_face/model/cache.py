"""Models derived from a source are built once and cached as mi_face `.npz` files (and arrays
derived from a model, such as its manifold harmonics, as plain `.npz` files).

Building a model can take seconds (the built-in model's construction; for imported models the
free albedo model, 7-8 s on ICT-FaceKit); a cached copy loads in a fraction of that. The key
covers the model package's own source files (an edited construction never meets a stale
cache), the kind and the inputs (for a file: its path, size and modification time); a damaged
cache file is rebuilt, never trusted.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..resources import cache_dir
from .face_model import FaceModel

_HERE = Path(__file__).parent


def _source_hash() -> bytes:
    h = hashlib.sha1()
    for f in sorted([*_HERE.glob("*.py"), *(_HERE / "data").glob("*.json")]):
        h.update(f.name.encode() + f.read_bytes())
    return h.digest()


def file_key(path) -> str:
    """A cache input that changes whenever the file does."""
    p = Path(path).resolve()
    st = p.stat()
    return f"{p}:{st.st_size}:{st.st_mtime_ns}"


def _path(kind: str, key: bytes) -> Path:
    """The cache file of `kind` for inputs identified by `key` under today's source."""
    h = hashlib.sha1(_source_hash())
    h.update(key)
    return cache_dir() / f"{kind}_{h.hexdigest()[:16]}.npz"


def _seal_path(path: Path) -> Path:
    return path.with_name(path.name + ".b2")


def _digest(path: Path) -> str:
    h = hashlib.blake2b()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _sealed(path: Path) -> bool:
    """Whether the cache file is complete and unchanged since it was written."""
    try:
        return _seal_path(path).read_text().strip() == _digest(path)
    except OSError:
        return False


def _seal(path: Path) -> None:
    from ..fileio import atomic_write_text

    atomic_write_text(_seal_path(path), _digest(path))


def _forget(path: Path) -> None:
    path.unlink(missing_ok=True)
    _seal_path(path).unlink(missing_ok=True)


def cached_model(kind: str, inputs: list[str], build: Callable[[], FaceModel]) -> FaceModel:
    """The model `build()` makes, from the cache when an earlier call made it."""
    path = _path(kind, "\0".join([kind, *inputs]).encode())
    if path.is_file():
        if _sealed(path):
            try:
                return FaceModel.load(path)
            except Exception:  # noqa: BLE001 - a damaged cache is rebuilt, never trusted
                pass
        _forget(path)
    model = build()
    try:
        from ..fileio import atomic_path

        with atomic_path(path) as tmp:
            model.save(tmp)
        _seal(path)
    except OSError:  # a read-only cache: the model is still good, only not kept
        pass
    return model


def cached_arrays(kind: str, key: bytes, build: Callable[[], dict]) -> dict:
    """The arrays `build()` returns ({name: array}), from the cache when an earlier call with
    the same `key` (bytes that identify the inputs) made them."""
    path = _path(kind, kind.encode() + b"\0" + key)
    if path.is_file():
        if _sealed(path):
            try:
                with np.load(path, allow_pickle=False) as z:
                    return {k: z[k] for k in z.files}
            except Exception:  # noqa: BLE001 - a damaged cache is rebuilt, never trusted
                pass
        _forget(path)
    arrays = build()
    try:
        from ..fileio import atomic_path

        with atomic_path(path) as tmp:
            np.savez(tmp, **arrays)
        _seal(path)
    except OSError:  # a read-only cache: the arrays are still good, only not kept
        pass
    return arrays
