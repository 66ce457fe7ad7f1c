"""Error measures against known truth, shared by fitting, the networks, benchmarks and
validation (one definition each).

- `geometric_error`: per-vertex distance (mm) over the face area after a similarity alignment
  of the estimate to the truth (scale, rotation and translation are not errors of the shape);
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


def geometric_error(model, V: np.ndarray, truth: np.ndarray) -> float:
    """Mean per-vertex distance (mm) over `model.face_mask` after similarity alignment."""
    face = model.face_mask
    return float(np.linalg.norm(align(V[face], truth[face]) - truth[face], axis=1).mean())


def photometric_error(model, camera: Camera, x: np.ndarray, V: np.ndarray, image: np.ndarray,
                      mask: np.ndarray) -> float:
    """Mean RGB L2 distance over `mask` between `image` and the raster of code x on V."""
    from .integrators.render import render_fitted

    img = render_fitted(model, x, V, camera, "raster")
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
