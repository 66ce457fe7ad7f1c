"""Error measures against known truth, shared by fitting, the networks, benchmarks and
validation (one definition each).

- `geometric_error`: per-vertex distance (mm) over the face area (or another mask, e.g.
  `inner_face_mask`: within 95 mm of the nose tip, as the NoW benchmark crops) after a
  similarity alignment of the estimate to the truth over that area (scale, rotation and
  translation are not errors of the shape);
- `photometric_error`: mean RGB L2 distance (linear [0, 1]) between an image and the raster of
  the fit over a mask (pixels the fit does not cover count as black);
- `landmark_error`: mean 2D distance (px) of the projected landmark vertices to the true
  landmarks, over the visible ones;
- `depth_error`: distance (mm) along the optical axis between two translations, which the
  alignment of the geometric error hides (a larger face farther away looks the same).
"""

from __future__ import annotations

import numpy as np

from .camera import Camera
from .geometry import align

INNER_RADIUS_MM = 95.0
NOSE_TIP = 30  # iBUG landmark


def geometric_error(model, V: np.ndarray, truth: np.ndarray,
                    mask: np.ndarray | None = None) -> float:
    """Mean per-vertex distance (mm) over `mask` (default `model.face_mask`) after a
    similarity alignment over the same vertices."""
    face = model.face_mask if mask is None else mask
    return float(np.linalg.norm(align(V[face], truth[face]) - truth[face], axis=1).mean())


def inner_face_mask(model, truth: np.ndarray, radius: float = INNER_RADIUS_MM) -> np.ndarray:
    """(N,) the face area's vertices within `radius` mm of the true shape's nose tip (the
    whole face area for a model without a nose-tip landmark)."""
    tip = model.landmarks[NOSE_TIP]
    if tip < 0:
        return model.face_mask
    return model.face_mask & (np.linalg.norm(truth - truth[tip], axis=1) <= radius)


def photometric_error(model, camera: Camera, x: np.ndarray, V: np.ndarray, image: np.ndarray,
                      mask: np.ndarray, albedo: np.ndarray | None = None) -> float:
    """Mean RGB L2 distance over `mask` between `image` and the raster of code x on V (with
    `albedo` (N, 3) instead of the code's when given)."""
    from .integrators.render import render_fitted

    img = render_fitted(model, x, V, camera, "raster", albedo)
    return float(np.linalg.norm(img - image, axis=-1)[mask].mean())


def landmark_error(model, camera: Camera, x: np.ndarray, V: np.ndarray, landmarks: np.ndarray,
                   confidence: np.ndarray) -> float:
    """Mean distance (px) of the projected landmark vertices of V to `landmarks` (68, 2)
    where `confidence` > 0."""
    c = model.layout().split(x)
    used = confidence > 0
    uv = camera.project_posed(V[model.landmarks[used]], c.rotation, c.translation)
    return float(np.linalg.norm(uv - landmarks[used], axis=1).mean())


def depth_error(translation: np.ndarray, truth: np.ndarray) -> float:
    """|t_z - t_z^true| (mm)."""
    return float(abs(translation[2] - truth[2]))
