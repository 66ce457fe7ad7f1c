"""The rasterized reference: the point integrator's model, rendered per pixel.

Per image, visibility is exact: one primary ray per pixel centre against the triangle mesh
(Mitsuba's Embree/BVH ray intersection, the z-buffer of a ray caster), detached. What a pixel
shows is then recomputed differentiably in Dr.Jit from the hit triangle's corners: the
Moeller-Trumbore barycentrics b of the pixel ray against the triangle at the current vertex
positions, albedo and normal interpolated with b, and the same SH shading as the point
integrator,

    c(pixel) = (sum_k b_k r_k) * sum_b gamma_b Y_b(R normalize(sum_k b_k n_k)).

Image, depth and normals are therefore differentiable with respect to albedo, lighting and the
vertex positions inside triangles; which triangle a pixel sees (silhouettes) is not.

A pixel that sees a triangle from behind is black, as for Mitsuba's one-sided diffuse BSDF.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..backend import dr, mi
from ..camera import Camera
from ..lighting import sh_basis
from .point import PointIntegrator
from .transfer import RayMesh, camera_visible


@dataclass
class RasterRender:
    """Per-pixel buffers of B images (H, W); Dr.Jit tensors are differentiable."""

    image: mi.TensorXf  # (B, H, W, 3) shaded linear radiance, 0 off the face
    depth: mi.TensorXf  # (B, H, W) camera-frame z (mm), 0 off the face
    normal: mi.TensorXf  # (B, H, W, 3) camera-frame (OpenCV) unit normals
    albedo: mi.TensorXf  # (B, H, W, 3)
    mask: np.ndarray  # (B, H, W) bool, the ray hit the face
    triangle_id: np.ndarray  # (B, H, W) int32, -1 where nothing was hit
    barycentrics: np.ndarray  # (B, H, W, 3) weights of the triangle's corners


def pixel_rays(camera: Camera) -> tuple[mi.Vector3f, mi.Vector3f]:
    """Unnormalised OpenCV-frame directions through every pixel centre (row-major), and the
    same directions in the view frame (x right, y up, z towards the camera) for Mitsuba."""
    j, i = np.meshgrid(np.arange(camera.width), np.arange(camera.height))
    x = ((j.ravel() + 0.5 - camera.cx) / camera.fx).astype(np.float32)
    y = ((i.ravel() + 0.5 - camera.cy) / camera.fy).astype(np.float32)
    one = np.ones_like(x)
    return mi.Vector3f(x, y, one), mi.Vector3f(x, -y, -one)


def barycentrics(d: mi.Vector3f, p0, p1, p2):
    """Moeller-Trumbore for rays from the origin along d: (b0, b1, b2, t)."""
    e1, e2 = p1 - p0, p2 - p0
    pvec = dr.cross(d, e2)
    inv_det = dr.rcp(dr.dot(e1, pvec))
    tvec = -p0
    b1 = dr.dot(tvec, pvec) * inv_det
    qvec = dr.cross(tvec, e1)
    b2 = dr.dot(d, qvec) * inv_det
    t = dr.dot(e2, qvec) * inv_det
    return 1.0 - b1 - b2, b1, b2, t


def _to_tensor(values, shape) -> mi.TensorXf:
    """A (lanes, C) Dr.Jit vector or Float as a (shape..., C) tensor, differentiably."""
    if isinstance(values, mi.Float):
        return mi.TensorXf(values, shape=shape)
    return mi.TensorXf(dr.ravel(values), shape=(*shape, len(values)))


class RasterIntegrator:
    """Renders codes of one model per pixel (see the module docstring)."""

    def __init__(self, model, point: PointIntegrator | None = None):
        self.model = model
        self.point = point or PointIntegrator(model)
        self.layout = self.point.layout
        self._triangles = mi.UInt32(np.ascontiguousarray(model.triangles, np.uint32).ravel())
        self._mesh = RayMesh(model.triangles, model.n_vertices, "raster")  # view frame

    def _hits(self, positions_view: np.ndarray, camera: Camera, rays_view: mi.Vector3f):
        """Primary-ray visibility at the given vertex positions: (hit mask, triangle ids)."""
        self._mesh.set_positions(positions_view)
        ray = mi.Ray3f(mi.Point3f(0.0), dr.normalize(rays_view))
        pi = self._mesh.scene.ray_intersect_preliminary(ray, coherent=True)
        hit = pi.is_valid()
        tri = dr.select(hit, pi.prim_index, 0)
        dr.eval(hit, tri)
        return hit, tri

    def vertex_visibility(self, positions_cv: np.ndarray,
                          points_cv: np.ndarray | None = None) -> np.ndarray:
        """z-buffer visibility with the mesh's vertices at these OpenCV-frame positions: of
        the vertices themselves (N,), or of other points on the surface (M, 3), e.g. texels.
        True where the ray from the camera centre reaches the point (a hit nearer than 0.1 %
        of its distance counts as occlusion)."""
        flip = np.array([1, -1, -1], np.float32)
        P = np.asarray(positions_cv, dtype=np.float32) * flip
        self._mesh.set_positions(P)
        Q = P if points_cv is None else np.asarray(points_cv, dtype=np.float32) * flip
        return camera_visible(self._mesh.scene, Q)

    def render(self, x: mi.TensorXf, camera: Camera, occlusion=None,
               vertices: mi.Float | None = None,
               albedo_offset: mi.Float | None = None) -> RasterRender:
        """Render the batch of codes x (B, size) at the camera's resolution; `occlusion` (a
        `transfer.Occlusion` of the B images) adds the transfer's correction (the face's own
        shadows, interpolated over each triangle) to the shading. `vertices` and
        `albedo_offset`: as in `PointIntegrator.render`."""
        B, N = x.shape[0], self.model.n_vertices
        H, W = camera.height, camera.width
        HW = H * W
        # every vertex of every image, lane = b * N + v
        pts = self.point.render(x, camera, vertices=vertices, albedo_offset=albedo_offset)
        d_cv, d_view = pixel_rays(camera)

        # Visibility, one image at a time (one BVH per geometry), detached.
        P = np.array(dr.detach(pts.position)).T.reshape(B, N, 3)
        flip = np.array([1, -1, -1], np.float32)  # OpenCV -> view frame
        hits = [self._hits(P[bi] * flip, camera, d_view) for bi in range(B)]
        mask = np.concatenate([np.array(h) for h, _ in hits])
        tri = mi.UInt32(np.concatenate([np.array(t) for _, t in hits]))
        hit = mi.Bool(mask)

        # Everything else for the whole batch at once, differentiable: lane = b * HW + pixel.
        lane = dr.arange(mi.UInt32, B * HW)
        hw = dr.opaque(mi.UInt32, HW)  # not a literal: another image size, the same kernels
        b = lane // hw
        d = dr.gather(mi.Vector3f, d_cv, lane % hw)
        corner = [dr.gather(mi.UInt32, self._triangles, 3 * tri + k) + b * N for k in range(3)]
        # Per-vertex quantities, flattened once (x0 y0 z0 x1 ...) for 3-wide gathers.
        pos, nrm, alb = dr.ravel(pts.position), dr.ravel(pts.normal), dr.ravel(pts.albedo)
        p = [dr.gather(mi.Point3f, pos, c) for c in corner]
        b0, b1, b2, t = barycentrics(d, *p)
        w = [dr.select(hit, bk, 0.0) for bk in (b0, b1, b2)]
        n_cam = dr.normalize(sum(w[k] * dr.gather(mi.Vector3f, nrm, corner[k])
                                 for k in range(3)))
        n_cam = dr.select(hit, n_cam, 0.0)
        albedo = sum(w[k] * dr.gather(mi.Color3f, alb, corner[k]) for k in range(3))
        # SH shading in the view frame (flip y and z of the OpenCV normal), exactly as in the
        # point integrator; gamma read from the flat code array.
        Y = sh_basis(n_cam.x, -n_cam.y, -n_cam.z)
        transfer = [Y] * 3
        corr = None if occlusion is None else occlusion.device_arrays()[1]
        if corr is not None:  # (B N 3 9,), corner indices are b N + v
            transfer = [[Y[i] + sum(w[k] * dr.gather(mi.Float, corr, (corner[k] * 3 + c) * 9 + i)
                                    for k in range(3)) for i in range(9)] for c in range(3)]
        g = b * self.layout.size + self.layout.slices()["gamma"].start
        shade = [sum(dr.gather(mi.Float, x.array, g + c * 9 + i) * transfer[c][i]
                     for i in range(9)) for c in range(3)]
        # One-sided: a triangle seen from behind (normal along the ray) is black.
        front = hit & (dr.detach(dr.dot(dr.cross(p[1] - p[0], p[2] - p[0]), d)) < 0)
        color = dr.select(front, mi.Color3f(albedo.x * shade[0], albedo.y * shade[1],
                                            albedo.z * shade[2]), 0.0)
        shape = (B, H, W)
        return RasterRender(
            image=_to_tensor(color, shape), depth=_to_tensor(dr.select(hit, t, 0.0), shape),
            normal=_to_tensor(n_cam, shape), albedo=_to_tensor(albedo, shape),
            mask=mask.reshape(shape),
            triangle_id=np.where(mask, np.array(tri), -1).astype(np.int32).reshape(shape),
            barycentrics=np.array(dr.detach(mi.Vector3f(*w))).T.reshape(*shape, 3))
