"""Turn the arrays an importer read into a `FaceModel`: units, frame, winding, metadata, albedo.

Every importer ends here, so every imported model is normalised the same way:
- lengths converted to mm (detected from the extent unless the user names the unit);
- the mesh centred on its landmarks (or its bounding box when it has none), the pivot of the
  code's rotation;
- triangles wound so normals face out of the face;
- `*_sigma` = the norm of each sigma-scaled basis vector (the prior std along that mode);
- face/skin regions and sliding-contour candidates derived from the landmarks;
- the built-in spectral albedo model attached when the source has no albedo.
"""

from __future__ import annotations

import numpy as np

from .. import geometry
from ..errors import ModelFileError
from .albedo import build_albedo_model
from .face_model import N_LANDMARKS, FaceModel
from .regions import contour_candidates, face_region
from .units import scale_to_mm


def mode_norms(basis: np.ndarray) -> np.ndarray:
    basis = np.asarray(basis, dtype=np.float64)
    return np.linalg.norm(basis.reshape(len(basis), -1), axis=1) if len(basis) else np.zeros(0)


def assemble(name: str, mean: np.ndarray, triangles: np.ndarray, id_basis: np.ndarray,
             exp_basis: np.ndarray | None = None, landmarks: np.ndarray | None = None,
             albedo_mean: np.ndarray | None = None, albedo_basis: np.ndarray | None = None,
             exp_names=(), expression_kind: str = "pca", units: str | None = None,
             source: str = "", license: str = "",
             face: np.ndarray | None = None, uv=None, uv_triangles=None,
             albedo_source: str = "") -> FaceModel:
    """Normalise the raw arrays of an imported model (see the module docstring)."""
    mean = np.asarray(mean, dtype=np.float64)
    n = len(mean)
    if mean.ndim != 2 or mean.shape[1] != 3:
        raise ModelFileError(f"{name}: mean shape must be (N, 3), got {mean.shape}")
    if not np.all(np.isfinite(mean)):
        raise ModelFileError(f"{name}: mean shape holds NaN or inf")
    scale, units = scale_to_mm(mean, units, name)
    triangles = np.asarray(triangles, dtype=np.int64)
    if triangles.ndim != 2 or triangles.shape[1] != 3 or len(triangles) == 0:
        raise ModelFileError(f"{name}: triangles must be (F, 3), got {triangles.shape}")
    if triangles.min() < 0 or triangles.max() >= n:
        raise ModelFileError(f"{name}: triangle indices out of range [0, {n})")
    id_basis = np.asarray(id_basis, dtype=np.float64).reshape(-1, n, 3) * scale
    exp_basis = (np.zeros((0, n, 3)) if exp_basis is None
                 else np.asarray(exp_basis, dtype=np.float64).reshape(-1, n, 3) * scale)
    mean = mean * scale

    if landmarks is None:
        landmarks = np.full(N_LANDMARKS, -1, dtype=np.int64)
    landmarks = np.asarray(landmarks, dtype=np.int64)
    if landmarks.shape != (N_LANDMARKS,):
        raise ModelFileError(f"{name}: expected {N_LANDMARKS} landmark indices, got "
                             f"{landmarks.shape}")
    if landmarks.max() >= n:
        raise ModelFileError(f"{name}: landmark vertex index {landmarks.max()} >= {n} vertices")
    defined = landmarks >= 0
    centre = (mean[landmarks[defined]].mean(0) if defined.sum() >= 3
              else 0.5 * (mean.min(0) + mean.max(0)))
    mean = mean - centre

    front = face if face is not None else None
    triangles = geometry.orient_outward(mean, triangles, front)
    normals = geometry.vertex_normals(mean, triangles)
    full = bool(defined.all())
    if face is None:
        face = face_region(mean, normals, landmarks) if full else np.ones(n, bool)

    if albedo_mean is None:
        albedo_mean, albedo_basis, albedo_sigma, skin = build_albedo_model(mean, normals,
                                                                           landmarks)
        albedo_source = "mi_face spectral skin model (mi_face.model.albedo)"
    else:
        albedo_mean = np.asarray(albedo_mean, dtype=np.float64).reshape(n, 3)
        albedo_basis = np.asarray(albedo_basis, dtype=np.float64).reshape(-1, n, 3)
        albedo_sigma = mode_norms(albedo_basis)
        skin = np.ones(n, bool)
    regions = {"face": np.asarray(face, bool), "skin": skin & np.asarray(face, bool)}
    cc = contour_candidates(mean, normals, landmarks, regions["face"]) if full else None
    return FaceModel(
        name=name, mean_shape=mean, id_basis=id_basis, exp_basis=exp_basis,
        albedo_mean=albedo_mean, albedo_basis=albedo_basis, triangles=triangles,
        landmarks=landmarks, id_sigma=mode_norms(id_basis), exp_sigma=mode_norms(exp_basis),
        albedo_sigma=albedo_sigma, exp_names=tuple(exp_names), expression_kind=expression_kind,
        contour_candidates=cc if cc is not None else np.zeros((0, 0), np.int64),
        regions=regions, uv=uv, uv_triangles=uv_triangles, source=source, source_units=units,
        license=license, albedo_source=albedo_source)
