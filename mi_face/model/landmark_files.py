"""Files that map the 68 iBUG landmarks to model vertices (for models that do not carry them).

Accepted:
- JSON: a list of 68 vertex indices (-1 for undefined), or an object with one such list under
  "landmarks" or "idx_to_landmark_verts" (ICT-FaceKit's vertex_indices.json);
- plain text: 68 integers;
- eos landmark mappings (`ibug_to_sfm.txt` style): lines `N = V` with 1-based iBUG number N;
- .npy/.npz: 68 integers, or a FLAME-style barycentric embedding (`lmk_face_idx`,
  `lmk_b_coords`; 51 points are iBUG 17..67, 68 points all of them), snapped to the corner of
  largest weight.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ..errors import ModelFileError
from .face_model import N_LANDMARKS


def _finish(idx, path: Path, n_vertices: int) -> np.ndarray:
    try:
        idx = np.asarray(idx, dtype=np.int64).ravel()
    except (TypeError, ValueError):
        raise ModelFileError(f"{path}: landmark indices must be integers") from None
    if idx.shape != (N_LANDMARKS,):
        raise ModelFileError(f"{path}: expected {N_LANDMARKS} landmark indices, found {idx.size}")
    if idx.min() < -1 or idx.max() >= n_vertices:
        raise ModelFileError(f"{path}: landmark vertex index outside [0, {n_vertices})")
    return idx


def _from_embedding(face_idx, bary, triangles, path: Path, n_vertices: int) -> np.ndarray:
    face_idx = np.asarray(face_idx, dtype=np.int64).ravel()
    bary = np.asarray(bary, dtype=np.float64).reshape(len(face_idx), 3)
    if triangles is None:
        raise ModelFileError(f"{path}: a barycentric landmark embedding needs the model's mesh")
    if face_idx.max() >= len(triangles):
        raise ModelFileError(f"{path}: embedding face index beyond the model's triangles")
    verts = triangles[face_idx, np.argmax(bary, axis=1)]
    out = np.full(N_LANDMARKS, -1, dtype=np.int64)
    if len(verts) == 51:
        out[17:] = verts
    elif len(verts) == N_LANDMARKS:
        out[:] = verts
    else:
        raise ModelFileError(f"{path}: embedding has {len(verts)} points; expected 51 or 68")
    return _finish(out, path, n_vertices)


def read_landmark_indices(path, n_vertices: int, triangles: np.ndarray | None = None):
    """(68,) vertex indices (-1 = undefined) from one of the files listed above."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such landmark file")
    suffix = path.suffix.lower()
    try:
        if suffix in (".npy", ".npz"):
            data = np.load(path, allow_pickle=False)
            if isinstance(data, np.lib.npyio.NpzFile):
                keys = set(data.files)
                if {"lmk_face_idx", "lmk_b_coords"} <= keys:
                    return _from_embedding(data["lmk_face_idx"], data["lmk_b_coords"],
                                           triangles, path, n_vertices)
                if "landmarks" not in keys:
                    raise ModelFileError(f"{path}: expected arrays 'landmarks' or "
                                         "'lmk_face_idx' + 'lmk_b_coords'")
                data = data["landmarks"]
            return _finish(data, path, n_vertices)
        text = path.read_text()
    except ModelFileError:
        raise
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise ModelFileError(f"{path}: unreadable landmark file ({e})") from None
    if suffix == ".json":
        try:
            d = json.loads(text)
        except ValueError as e:
            raise ModelFileError(f"{path}: invalid JSON ({e})") from None
        if isinstance(d, dict):
            for key in ("landmarks", "idx_to_landmark_verts"):
                if key in d:
                    return _finish(d[key], path, n_vertices)
            raise ModelFileError(f"{path}: no 'landmarks' list in the JSON object")
        return _finish(d, path, n_vertices)
    mappings = re.findall(r"^\s*\"?(\d+)\"?\s*=\s*\"?(\d+)\"?", text, flags=re.M)
    if mappings:  # eos: 1-based iBUG number = vertex index
        out = np.full(N_LANDMARKS, -1, dtype=np.int64)
        for k, v in mappings:
            if not 1 <= int(k) <= N_LANDMARKS:
                raise ModelFileError(f"{path}: iBUG landmark number {k} outside 1..68")
            out[int(k) - 1] = int(v)
        return _finish(out, path, n_vertices)
    try:
        values = [int(t) for t in text.split()]
    except ValueError:
        raise ModelFileError(f"{path}: expected 68 integers or `N = V` mappings") from None
    return _finish(values, path, n_vertices)
