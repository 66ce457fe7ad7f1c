"""Measuring a dense detector's correspondence on path-traced faces of a model (the method is
in `detect.correspondence`'s docstring; this part renders, so it sits above the integrators)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError
from .correspondence import DenseCorrespondence, topology_key

# The thresholds of the consistency test (detect.correspondence): MediaPipe's points scatter
# by a median 4 mm over views of different people on ICT's mean shape.
INLIER_MM = 10.0
MIN_INLIER_SHARE = 0.75
MAX_SPREAD_MM = 6.0


def surface_hits(model, camera, code, V: np.ndarray, points: np.ndarray):
    """Where the camera rays through `points` (P, 2) px first hit the posed mesh of shape V:
    (triangle (P,) int, -1 for a miss; barycentrics (P, 3))."""
    from ..backend import mi
    from ..camera import VIEW_FROM_OPENCV, pose_to_camera
    from ..integrators import path

    R, t = pose_to_camera(code.rotation, code.translation)
    P_cv = V.astype(np.float64) @ R.T + t
    scene = mi.load_dict({"type": "scene", "face": path.mesh(P_cv, model.triangles,
                                                             np.full_like(P_cv, 0.5))})
    d_cv = np.stack([(points[:, 0] - camera.cx) / camera.fx,
                     (points[:, 1] - camera.cy) / camera.fy, np.ones(len(points))], 1)
    d_cv /= np.linalg.norm(d_cv, axis=1, keepdims=True)
    d_view = d_cv @ VIEW_FROM_OPENCV.T
    ray = mi.Ray3f(mi.Point3f(0.0, 0.0, 0.0), mi.Vector3f(*d_view.T.astype(np.float32)))
    si = scene.ray_intersect(ray)
    valid = np.asarray(si.is_valid(), bool)
    tri = np.where(valid, np.asarray(si.prim_index, np.int64), -1)
    hit = d_cv * np.asarray(si.t, np.float64)[:, None]
    bary = np.zeros((len(points), 3))
    for i in np.flatnonzero(valid):
        a, b, c = P_cv[model.triangles[tri[i]]]
        m = np.stack([b - a, c - a], 1)
        uv, *_ = np.linalg.lstsq(m, hit[i] - a, rcond=None)
        bary[i] = [1 - uv.sum(), uv[0], uv[1]]
    return tri, np.clip(bary, 0.0, 1.0)


# The faces measured on are drawn from their own random stream: `mi-face bench fit` draws its
# cases from seed 0 upwards, and a correspondence measured on the benchmark's own faces
# would score itself.
SEED = 7919


@dataclass(frozen=True)
class View:
    """One measured view: the detected dense points (P, 2) px, the face box's size, and the
    true code, shape and camera (what `fitting.dense.calibrate_noise` fits against)."""

    points: np.ndarray
    size: float
    code: object
    vertices: np.ndarray
    camera: object


def build_correspondence(model, detector, views: int = 24, size: int = 320, spp: int = 64,
                         envmaps=(), seed: int = SEED, progress=print, head=None
                         ) -> tuple[DenseCorrespondence, list[View]]:
    """Measure the correspondence of `detector` (a backend with dense points) on `views`
    path-traced faces of `model` (see the module docstring), showing the whole `head`
    (`data.head.Head`) when given; also the views it was measured on."""
    from ..camera import Camera
    from ..data.synthetic import make_case

    camera = Camera.from_fov(size, size, 25)
    rng = np.random.default_rng(seed)
    mean = model.mean_shape.astype(np.float64)
    placed, corners, found = [], [], 0
    seen = []
    for k in range(views):
        case = make_case(model, camera, rng, envmaps, spp=spp,
                         background_kind="environment" if len(envmaps) else "noise",
                         head=head)
        true_centre = case.landmarks[case.confidence > 0].mean(0)
        faces = [f for f in detector.detect(case.image) if f.dense is not None]
        if not faces:
            progress(f"  view {k + 1}/{views}: no face found")
            continue
        face = min(faces, key=lambda f: np.linalg.norm(f.dense.mean(0) - true_centre))
        # Against the whole mesh the image shows: a point on an eye hits the eyeball, not
        # the face behind it, and a hit counts only on the face model's own triangles.
        mesh = model if head is None else head.model
        shown = case.vertices if head is None else mesh.shape(case.code.alpha, case.code.delta)
        tri, bary = surface_hits(mesh, camera, case.code, shown, face.dense)
        corner = np.where(tri[:, None] >= 0, mesh.triangles[np.maximum(tri, 0)], -1)
        off_face = (corner >= model.n_vertices).any(1)
        tri[off_face], corner[off_face] = -1, -1
        pos = np.einsum("pk,pkd->pd", bary, mean[np.maximum(corner, 0)])
        pos[tri < 0] = np.nan
        placed.append(pos)
        corners.append(corner)
        seen.append(View(face.dense, face.size, case.code, case.vertices, camera))
        found += 1
        progress(f"  view {k + 1}/{views}: yaw {np.degrees(case.code.rotation[1]):+.0f}, "
                 f"{int((tri >= 0).sum())} of {len(tri)} points on the face")
    if found < max(3, views // 2):
        raise ConfigError(f"the {detector.name} detector found the face in only {found} of "
                          f"{views} views of {model.name!r}; no correspondence can be measured")
    vertices, spread = _placements(np.stack(placed), np.stack(corners), mean)
    residual = np.stack([np.linalg.norm(v.points - v.camera.project_posed(
        v.vertices[np.maximum(vertices, 0)], v.code.rotation, v.code.translation), axis=1)
        / v.size for v in seen])  # (K, P)
    # The per-axis RMS over the views, the views where the detector erred most included: the
    # landmark stage's Gaussian term needs the errors' mean square, and a detector errs like
    # that on photos too. (The median's sigma is 2.6x smaller on ICT and fitted worse:
    # 12 % instead of 18 % of the mean face's error removed on ICT, -22 % instead of 3 % on
    # the built-in model, docs/notes/fitting-log.md.)
    noise = np.where(vertices >= 0, np.sqrt(np.mean(residual ** 2, 0) / 2), np.nan)
    return DenseCorrespondence(detector.name, topology_key(model), vertices, spread, noise,
                               found), seen


def _placements(placed: np.ndarray, corners: np.ndarray, mean: np.ndarray):
    """placed (K, P, 3) mean-shape positions (NaN for a miss), corners (K, P, 3) the hit
    triangles' vertices, over K views -> each point's vertex (P,) (-1: not kept) and spread
    (P,) mm."""
    K, P, _ = placed.shape
    vertices = np.full(P, -1, np.int64)
    spread = np.full(P, np.nan)
    for p in range(P):
        x = placed[:, p]
        hit = np.isfinite(x[:, 0])
        if hit.sum() < MIN_INLIER_SHARE * K:
            continue
        med = np.median(x[hit], axis=0)
        inl = hit & (np.linalg.norm(np.nan_to_num(x) - med, axis=1) < INLIER_MM)
        if inl.sum() < MIN_INLIER_SHARE * K:
            continue
        centre = x[inl].mean(0)
        spread[p] = float(np.sqrt(np.mean(np.sum((x[inl] - centre) ** 2, 1))))
        if spread[p] > MAX_SPREAD_MM:
            continue
        cand = np.unique(corners[inl, p].ravel())
        vertices[p] = cand[np.argmin(np.linalg.norm(mean[cand] - centre, axis=1))]
    return vertices, spread
