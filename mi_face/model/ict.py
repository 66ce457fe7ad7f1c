"""ICT-FaceKit importer: a user's checkout (FaceXModel/*.obj) or the packed `.npz`.

ICT-FaceKit Light (MIT licence): 26,719-vertex head in centimetres, identity modes stored as
full meshes at +1 standard deviation (identity000..099.obj), ARKit-style expression blendshapes
as full meshes (jawOpen.obj, ...), 68 iBUG landmarks in `vertex_indices.json`. Each mode's
delta is mode mesh - neutral mesh. Polygons are quads (and a few triangles), split here
keeping their winding.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .. import geometry
from ..errors import ModelFileError
from .assemble import assemble
from .face_model import FaceModel

LICENSE = ("ICT-FaceKit, Copyright (c) 2020 USC Institute for Creative Technologies, "
           "MIT licence")
FACE_AREAS = {"full": 9409, "narrow": 6706}  # vertex counts of the face areas (0..n-1)


def _read_obj(path: Path, with_faces: bool = False):
    """Vertices (N, 3) and, optionally, polygons (F, 4) with -1 padding and UV polygons."""
    try:
        text = path.read_text()
    except OSError as e:
        raise ModelFileError(f"{path}: cannot read ({e})") from None
    except UnicodeDecodeError:
        raise ModelFileError(f"{path}: not a text OBJ file") from None
    v = re.findall(r"^v\s+(\S+)\s+(\S+)\s+(\S+)", text, flags=re.M)
    if not v:
        raise ModelFileError(f"{path}: no vertices (is it an OBJ file?)")
    try:
        V = np.array(v, dtype=np.float64)
    except ValueError:
        raise ModelFileError(f"{path}: malformed vertex line") from None
    if not with_faces:
        return V, None, None, None
    polys, uv_polys = [], []
    for line in re.findall(r"^f\s+(.+)$", text, flags=re.M):
        corners = line.split()
        if not 3 <= len(corners) <= 4:
            raise ModelFileError(f"{path}: only triangles and quads are supported")
        ids = [c.split("/") for c in corners]
        polys.append([int(c[0]) - 1 for c in ids] + [-1] * (4 - len(ids)))
        uv_polys.append([int(c[1]) - 1 if len(c) > 1 and c[1] else -1 for c in ids]
                        + [-1] * (4 - len(ids)))
    vt = re.findall(r"^vt\s+(\S+)\s+(\S+)", text, flags=re.M)
    uv = np.array(vt, dtype=np.float64) if vt else None
    return V, np.array(polys, dtype=np.int64), uv, np.array(uv_polys, dtype=np.int64)


def _face_mask(n_vertices: int) -> np.ndarray:
    """The ICT "full face area" (vertices 0..9408) as the model's face region."""
    face = np.zeros(n_vertices, bool)
    face[: FACE_AREAS["full"]] = True
    return face


def _finish(name, neutral, quads, id_deltas, exp_deltas, exp_names, landmarks, uv, quads_uv,
            area, units, source) -> FaceModel:
    if area is not None and area not in FACE_AREAS:
        raise ModelFileError(f"unknown ICT face area {area!r}; choose full or narrow")
    F = geometry.triangulate_polygons(quads)
    uv_tri = None
    if uv is not None and quads_uv is not None:
        uv_tri = geometry.triangulate_polygons(quads_uv)
        if uv_tri.shape != F.shape or uv_tri.min() < 0 or uv_tri.max() >= len(uv):
            uv, uv_tri = None, None  # inconsistent texture layout: keep the geometry only
    model = assemble(name, neutral, F, id_deltas, exp_deltas, landmarks=landmarks,
                     exp_names=exp_names, expression_kind="blendshape", units=units,
                     source=source, license=LICENSE,
                     face=_face_mask(len(neutral)), uv=uv, uv_triangles=uv_tri)
    if area is not None:
        model = model.restricted(np.arange(FACE_AREAS[area]), name=f"{name} ({area} face area)")
    return model


def load_ict_npz(path, area: str | None = None, units: str | None = None) -> FaceModel:
    """The packed model (`ict_facekit_light.npz`: neutral, identity_deltas, ...), built once
    and then read from the cache (`model.cache`)."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file")
    from .cache import cached_model, file_key

    return cached_model("ict", [file_key(path), str(area), str(units)],
                        lambda: _load_ict_npz(path, area, units))


def _load_ict_npz(path: Path, area: str | None, units: str | None) -> FaceModel:
    keys = ("neutral", "identity_deltas", "expression_deltas", "expression_names", "quads",
            "landmarks_multipie68")
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise ModelFileError(f"{path}: not a packed ICT-FaceKit model (missing "
                                     f"{', '.join(missing)})")
            d = {k: z[k] for k in z.files}
    except ModelFileError:
        raise
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file") from None
    except Exception as e:  # noqa: BLE001 - zip/npy decoding errors
        raise ModelFileError(f"{path}: corrupt or truncated npz ({e})") from None
    return _finish("ICT-FaceKit", d["neutral"], d["quads"], d["identity_deltas"],
                   d["expression_deltas"], d["expression_names"], d["landmarks_multipie68"],
                   d.get("uv"), d.get("quads_uv"), area, units, f"ICT-FaceKit packed: {path}")


def load_ict_directory(path, area: str | None = None, units: str | None = None) -> FaceModel:
    """A user's ICT-FaceKit checkout: `FaceXModel/` (or the repository root holding it)."""
    root = Path(path)
    if (root / "FaceXModel").is_dir():
        root = root / "FaceXModel"
    neutral_path = root / "generic_neutral_mesh.obj"
    index_path = root / "vertex_indices.json"
    for p in (neutral_path, index_path):
        if not p.is_file():
            raise ModelFileError(f"{root}: not an ICT-FaceKit FaceXModel folder ({p.name} missing)")
    try:
        index = json.loads(index_path.read_text())
    except ValueError as e:
        raise ModelFileError(f"{index_path}: invalid JSON ({e})") from None
    if "idx_to_landmark_verts" not in index:
        raise ModelFileError(f"{index_path}: lacks idx_to_landmark_verts")
    neutral, quads, uv, quads_uv = _read_obj(neutral_path, with_faces=True)

    def delta(p: Path) -> np.ndarray:
        V, *_ = _read_obj(p)
        if V.shape != neutral.shape:
            raise ModelFileError(f"{p}: {len(V)} vertices, the neutral mesh has {len(neutral)}")
        return V - neutral

    id_files = sorted(root.glob("identity[0-9][0-9][0-9].obj"))
    if not id_files:
        raise ModelFileError(f"{root}: no identityNNN.obj files")
    names = [n for n in index.get("expressions", []) if (root / f"{n}.obj").is_file()]
    id_deltas = np.stack([delta(p) for p in id_files])
    exp_deltas = (np.stack([delta(root / f"{n}.obj") for n in names]) if names
                  else np.zeros((0,) + neutral.shape))
    return _finish("ICT-FaceKit", neutral, quads, id_deltas, exp_deltas, names,
                   index["idx_to_landmark_verts"], uv, quads_uv, area, units,
                   f"ICT-FaceKit checkout: {root} ({len(id_files)} identity, {len(names)} "
                   "expression modes)")


def load_ict(path, area: str | None = None, units: str | None = None) -> FaceModel:
    p = Path(path)
    if p.is_dir():
        return load_ict_directory(p, area, units)
    if p.suffix.lower() == ".npz":
        return load_ict_npz(p, area, units)
    raise ModelFileError(f"{path}: give the FaceXModel folder or the packed .npz")
