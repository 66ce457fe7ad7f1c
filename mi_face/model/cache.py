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


def cached_model(kind: str, inputs: list[str], build: Callable[[], FaceModel]) -> FaceModel:
    """The model `build()` makes, from the cache when an earlier call made it."""
    path = _path(kind, "\0".join([kind, *inputs]).encode())
    if path.is_file():
        try:
            return FaceModel.load(path)
        except Exception:  # noqa: BLE001 - a damaged cache is rebuilt, never trusted
            path.unlink(missing_ok=True)
    model = build()
    try:
        model.save(path)
    except OSError:  # a read-only cache: the model is still good, only not kept
        pass
    return model


def cached_arrays(kind: str, key: bytes, build: Callable[[], dict]) -> dict:
    """The arrays `build()` returns ({name: array}), from the cache when an earlier call with
    the same `key` (bytes that identify the inputs) made them."""
    path = _path(kind, kind.encode() + b"\0" + key)
    if path.is_file():
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception:  # noqa: BLE001 - a damaged cache is rebuilt, never trusted
            path.unlink(missing_ok=True)
    arrays = build()
    tmp = path.with_suffix(".tmp.npz")
    try:
        np.savez(tmp, **arrays)
        tmp.replace(path)
    except OSError:  # a read-only cache: the arrays are still good, only not kept
        tmp.unlink(missing_ok=True)
    return arrays
