"""The photo's colours in the model's UV layout: a texture of what the camera saw.

For a model with texture coordinates (ICT-FaceKit, the Surrey model) and a fit (code x,
vertices), every texel of the unit UV square covered by a triangle gets its surface point (the
triangle's barycentric mix of the posed vertices); where that point faces the camera, lies in
the image and is not hidden (a ray cast against the posed mesh, `RasterIntegrator`), it takes
the photo's colour there (bilinear), else it is masked out. The fitted albedo is laid out the
same way, so the two can be compared texel by texel.

    texture = photo_texture(model, x, V, camera, image, size=512)   # PhotoTexture
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..camera import Camera, pose_to_camera


@dataclass(frozen=True)
class PhotoTexture:
    photo: np.ndarray  # (S, S, 3) linear RGB sampled from the image, 0 where not seen
    seen: np.ndarray  # (S, S) bool: texels the camera saw
    albedo: np.ndarray  # (S, S, 3) the fitted albedo, 0 outside the layout
    covered: np.ndarray  # (S, S) bool: texels inside the UV layout


def uv_texels(uv: np.ndarray, uv_triangles: np.ndarray, size: int):
    """(texel rows, texel cols, triangle, barycentrics (M, 3)) of the texels whose centres lie
    in a triangle of the UV layout (unit square, v up: row 0 is v = 1); first triangle wins."""
    T = uv[uv_triangles] * size  # (F, 3, 2) in texel units, x = u, y = v
    T[..., 1] = size - T[..., 1]  # rows count down from v = 1
    lo = np.clip(np.floor(T.min(1) - 0.5).astype(int), 0, size - 1)
    hi = np.clip(np.ceil(T.max(1) - 0.5).astype(int), 0, size - 1)
    w, h = hi[:, 0] - lo[:, 0] + 1, hi[:, 1] - lo[:, 1] + 1
    tri = np.repeat(np.arange(len(T)), w * h)
    k = np.arange(len(tri)) - np.repeat(np.cumsum(w * h) - w * h, w * h)
    cols = lo[tri, 0] + k % w[tri]
    rows = lo[tri, 1] + k // w[tri]
    p = np.stack([cols + 0.5, rows + 0.5], 1)
    a, b, c = T[tri, 0], T[tri, 1], T[tri, 2]
    v0, v1, v2 = b - a, c - a, p - a
    den = v0[:, 0] * v1[:, 1] - v1[:, 0] * v0[:, 1]
    ok = np.abs(den) > 1e-12
    den = np.where(ok, den, 1.0)
    l1 = (v2[:, 0] * v1[:, 1] - v1[:, 0] * v2[:, 1]) / den
    l2 = (v0[:, 0] * v2[:, 1] - v2[:, 0] * v0[:, 1]) / den
    bary = np.stack([1 - l1 - l2, l1, l2], 1)
    inside = ok & (bary >= -1e-6).all(1)
    rows, cols, tri, bary = rows[inside], cols[inside], tri[inside], bary[inside]
    _, first = np.unique(rows * size + cols, return_index=True)
    return rows[first], cols[first], tri[first], bary[first]


def photo_texture(model, x: np.ndarray, vertices: np.ndarray, camera: Camera,
                  image: np.ndarray, size: int = 512,
                  albedo: np.ndarray | None = None) -> PhotoTexture:
    """See the module docstring; `model` must have texture coordinates; `albedo` (N, 3)
    replaces the code's (a fit's, with Opt's skin-colour detail)."""
    from ..errors import ConfigError
    from .render import decoders

    if model.uv is None or model.uv_triangles is None:
        raise ConfigError(f"{model.name} has no texture coordinates")
    c = model.layout().split(x)
    rows, cols, tri, bary, corners = _model_texels(model, size)
    R, t = pose_to_camera(c.rotation, c.translation)
    P = (vertices @ R.T + t).astype(np.float32)
    X = _interpolate(P, corners, bary)  # the texels' surface points, camera frame
    F = model.triangles
    n = np.cross(P[F[:, 1]] - P[F[:, 0]], P[F[:, 2]] - P[F[:, 0]])[tri]  # their faces' normals
    uvp = camera.project(X)
    H, W = image.shape[:2]
    seen = (np.einsum("md,md->m", n, X) < 0) & (X[:, 2] > 0) & (uvp[:, 0] >= 0) & \
        (uvp[:, 0] < W) & (uvp[:, 1] >= 0) & (uvp[:, 1] < H)
    if seen.any():
        seen[seen] = decoders(model)[1].vertex_visibility(P, X[seen])
    photo = np.zeros((size, size, 3), np.float32)
    photo[rows[seen], cols[seen]] = _bilinear(np.asarray(image, np.float32), uvp[seen])
    seen_map = np.zeros((size, size), bool)
    seen_map[rows[seen], cols[seen]] = True
    rho = model.albedo(c.beta) if albedo is None else albedo
    albedo = np.zeros((size, size, 3), np.float32)
    albedo[rows, cols] = _interpolate(np.asarray(rho, np.float32), corners, bary)
    covered = np.zeros((size, size), bool)
    covered[rows, cols] = True
    return PhotoTexture(photo, seen_map, albedo, covered)


@lru_cache(maxsize=4)
def _model_texels(model, size: int):
    """`uv_texels` of a model's layout and the texels' triangle corners (M, 3), barycentrics
    in float32: once per model and size in a process (a batch of fits writes one texture per
    image; FaceModel hashes by identity), and from the disk cache (`model.cache`) in a fresh
    one, where computing them cost a cold ICT fit 0.5 s."""
    from ..model.cache import cached_arrays

    def build() -> dict:
        rows, cols, tri, bary = uv_texels(model.uv, model.uv_triangles, size)
        return {"rows": rows.astype(np.int32), "cols": cols.astype(np.int32),
                "triangles": tri.astype(np.int32), "barycentrics": bary.astype(np.float32)}

    # the key holds this file's source: an edited `uv_texels` never meets a stale layout
    key = Path(__file__).read_bytes() + b"".join(np.ascontiguousarray(a).tobytes() for a in (
        model.uv, model.uv_triangles, np.array([size])))
    t = cached_arrays("uv_texels", key, build)
    tri = t["triangles"]
    out = (t["rows"], t["cols"], tri, t["barycentrics"], model.triangles[tri])
    for a in out:
        a.setflags(write=False)
    return out


def _interpolate(values: np.ndarray, corners: np.ndarray, bary: np.ndarray) -> np.ndarray:
    """(M, D) barycentric mixes of per-vertex `values` (N, D) at the corners (M, 3)."""
    return bary[:, :1] * values[corners[:, 0]] + bary[:, 1:2] * values[corners[:, 1]] + \
        bary[:, 2:] * values[corners[:, 2]]


def _bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Colours at continuous pixel coordinates (pixel centres at +0.5), clamped at the border;
    in the image's precision."""
    H, W = image.shape[:2]
    x = np.clip(uv[:, 0] - 0.5, 0, W - 1)
    y = np.clip(uv[:, 1] - 0.5, 0, H - 1)
    x0, y0 = np.minimum(x.astype(int), W - 2 if W > 1 else 0), \
        np.minimum(y.astype(int), H - 2 if H > 1 else 0)
    fx, fy = (x - x0)[:, None].astype(image.dtype), (y - y0)[:, None].astype(image.dtype)
    x1, y1 = np.minimum(x0 + 1, W - 1), np.minimum(y0 + 1, H - 1)
    top = image[y0, x0] * (1 - fx) + image[y0, x1] * fx
    bottom = image[y1, x0] * (1 - fx) + image[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def write_textured_obj(path, model, vertices: np.ndarray, texture_png: str) -> None:
    """An OBJ with the model's texture coordinates and an .mtl beside it naming
    `texture_png` (a file name in the same folder)."""
    from pathlib import Path

    from ..fileio import atomic_write_text

    path = Path(path)
    mtl = path.with_suffix(".mtl")
    V = np.asarray(vertices, dtype=np.float64)
    head = f"mtllib {mtl.name}\nusemtl photo\n"
    atomic_write_text(mtl, f"newmtl photo\nKd 1 1 1\nmap_Kd {texture_png}\n")
    atomic_write_text(path, head + ("v %.5f %.5f %.5f\n" * len(V)) % tuple(V.ravel())
                      + _uv_and_face_lines(model))


@lru_cache(maxsize=4)
def _uv_and_face_lines(model) -> str:
    """The OBJ's texture coordinates and faces: the same for every fit of a model."""
    n = len(model.triangles)
    faces = np.stack([model.triangles + 1, model.uv_triangles + 1], -1).reshape(n, 6)
    return ("vt %.6f %.6f\n" * len(model.uv)) % tuple(np.asarray(model.uv, float).ravel()) \
        + ("f %d/%d %d/%d %d/%d\n" * n) % tuple(faces.ravel().tolist())
