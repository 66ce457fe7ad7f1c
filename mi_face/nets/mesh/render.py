"""Pictures of mesh-AE outputs: meshes rendered by the raster reference, per-vertex heat maps,
and image grids (for VAE samples and part-interpolation sequences)."""

from __future__ import annotations

import numpy as np

from ...camera import Camera
from ...model.face_model import FaceModel


def heat_colors(d: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """(N, 3) linear RGB from per-vertex distances: blue (0) to red (vmax) through 'jet'-like
    turbo, as the distance maps of 000 Fig. 18."""
    from matplotlib import colormaps

    from ...data.color import srgb_to_linear

    vmax = float(np.max(d)) if vmax is None else vmax
    c = colormaps["turbo"](np.clip(np.asarray(d) / max(vmax, 1e-12), 0, 1))[:, :3]
    return srgb_to_linear(c)


def render_mesh(V: np.ndarray, triangles: np.ndarray, colors: np.ndarray | None = None,
                size: int = 192, yaw_deg: float = 0.0) -> np.ndarray:
    """(size, size, 3) linear image of one mesh (mm) under the default frontal light, framed
    to fill the image (raster reference: z-buffered, per-pixel shading)."""
    from ...integrators.render import render_image

    V = np.asarray(V, np.float64)
    V = V - 0.5 * (V.max(0) + V.min(0))
    model = FaceModel.rigid("mesh", V, np.asarray(triangles), 0.35 if colors is None else colors)
    code = model.layout().default()
    extent = float(np.ptp(V[:, :2], 0).max())
    fov = 25.0
    code.translation = np.array([0.0, 0.0, 1.15 * extent / (2 * np.tan(np.radians(fov / 2)))
                                 + float(V[:, 2].max())])
    code.rotation = np.array([0.0, np.radians(yaw_deg), 0.0])
    # A key light from the upper left-front over the ambient term, so that shape shows:
    # the first SH band (Y_1 = y, z, x) of the shading, in the model frame (+z to the viewer).
    key = np.array([-0.35, 0.45, 0.82])
    code.gamma = code.gamma.copy()
    code.gamma[:, 1:4] = 0.45 * code.gamma[:, :1] * key[[1, 2, 0]]
    return render_image(model, code, Camera.from_fov(size, size, fov_y_deg=fov), "raster")


def grid(images: list[np.ndarray], columns: int, pad: int = 2) -> np.ndarray:
    """Tile equally sized (H, W, 3) images row by row on a white background."""
    H, W = images[0].shape[:2]
    rows = -(-len(images) // columns)
    out = np.ones((rows * (H + pad) + pad, columns * (W + pad) + pad, 3), np.float32)
    for i, img in enumerate(images):
        r, c = divmod(i, columns)
        out[pad + r * (H + pad): pad + r * (H + pad) + H,
            pad + c * (W + pad): pad + c * (W + pad) + W] = img[..., :3]
    return out
