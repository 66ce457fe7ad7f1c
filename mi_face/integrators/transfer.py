"""Visibility for the SH-Lambertian decoder: which vertices the camera sees, and how much of
each vertex's sky the face itself hides (precomputed radiance transfer, Sloan et al. 2002).

The decoder shades c = r * sum_b gamma_b Y_b(n): the irradiance of an unoccluded surface.
With the face in the way the irradiance over pi is

    E(n) / pi = sum_b L_b T_b,   T_b = 1/pi int_{H(n)} V(w) max(n.w, 0) Y_b(w) dw

(V the visibility of direction w from the vertex, L_b the radiance SH of the light). In the
code's gamma units (gamma_b = (A_l / pi) L_b, `mi_face.lighting`) the shading is
sum_b gamma_b T~_b with the transfer T~_b = (pi / A_l) T_b, which is Y_b(n) exactly where
nothing is occluded. Cosine-weighted sampling (pdf max(n.w, 0) / pi) makes the Monte-Carlo
estimate T_b = mean_k V(w_k) Y_b(w_k); the shadowing is estimated from the blocked samples
alone, -mean_k (1 - V_k) Y_b(w_k) (times pi / A_l), so that it is exactly zero on a vertex that
sees the whole hemisphere.

`Occlusion` holds, per vertex, the camera visibility (a ray from the camera centre reaches the
vertex: the z-buffer test the point integrator cannot do by backface culling alone) and the
*shadowing* T~_b - Y_b(n), the part of the transfer that the unoccluded model lacks. The
decoder adds sum_b gamma_b shadowing_b to its shading. Both are computed by Mitsuba ray casts
against the current mesh and held constant while the code changes a little (within one
Gauss-Newton step, as visibility is in thesis ch. 2.2.3): the derivative through Y_b(n) and
everything else stays exact, only the change of the occlusion itself is not differentiated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..backend import dr, mi
from ..lighting import GAMMA_PER_RADIANCE, sh_basis


@dataclass(frozen=True)
class Occlusion:
    """Per-vertex visibility of one or more images (B of them), view frame.

    camera_visible: (B, N) bool, the camera sees the vertex (not hidden by the face);
    shadowing: (B, N, 9) float32, T~_b - Y_b(n) in the code's gamma units (<= 0 in band 0)."""

    camera_visible: np.ndarray
    shadowing: np.ndarray

    @staticmethod
    def stack(items: list[Occlusion]) -> Occlusion:
        return Occlusion(np.concatenate([o.camera_visible for o in items]),
                         np.concatenate([o.shadowing for o in items]))

    def device_arrays(self) -> tuple[mi.Bool, mi.Float]:
        """Flat Dr.Jit arrays for the decoder: visibility (B N,), shadowing (B N 9,)."""
        return (mi.Bool(np.ascontiguousarray(self.camera_visible.ravel())),
                mi.Float(np.ascontiguousarray(self.shadowing.ravel(), dtype=np.float32)))


class OcclusionCaster:
    """Ray casts against one mesh topology (a model's triangles) at changing vertex
    positions: `occlusion(positions_cv, normals_cv)` gives the `Occlusion` of one image.

    rays: directions per vertex (stratified cosine-weighted samples; 64 give a standard error
    of about 0.03 on band 0 of a half-occluded vertex); `seed` fixes them, so that a refresh
    at an unchanged mesh gives the same values (no noise enters a Gauss-Newton energy
    comparison)."""

    def __init__(self, triangles: np.ndarray, n_vertices: int, rays: int = 64, seed: int = 0):
        from . import path

        self.n_vertices = n_vertices
        side = max(int(round(np.sqrt(rays))), 1)
        self.rays = side * side
        zeros = np.zeros((n_vertices, 3))
        scene = mi.load_dict({"type": "scene",
                              "face": path.mesh(zeros, triangles, zeros + 0.5, name="occluder")})
        self._scene, self._params = scene, mi.traverse(scene)
        # Stratified samples of the unit square, jittered once: the same pattern every call.
        rng = np.random.default_rng(seed)
        i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
        jitter = rng.random((2, side, side))
        self._square = np.stack([(i + jitter[0]) / side, (j + jitter[1]) / side], -1) \
            .reshape(-1, 2).astype(np.float32)

    def _set_positions(self, P_view: np.ndarray) -> None:
        self._params["face.vertex_positions"] = mi.Float(
            np.ascontiguousarray(P_view, dtype=np.float32).ravel())
        self._params.update()

    def occlusion(self, positions_cv: np.ndarray, normals_cv: np.ndarray,
                  shadows: bool = True, vertex_ids: np.ndarray | None = None) -> Occlusion:
        """Occlusion of the mesh at these OpenCV camera-frame positions (N, 3) with unit
        normals (N, 3); `shadows=False` leaves the shadowing at zero (visibility only).
        `vertex_ids` casts rays from those vertices only (the others keep visible and
        unshadowed): what a solver's sampled lanes read."""
        flip = np.array([1, -1, -1], np.float32)  # OpenCV -> view frame
        P = np.asarray(positions_cv, np.float32) * flip
        n = np.asarray(normals_cv, np.float32) * flip
        self._set_positions(P)
        ids = np.arange(len(P)) if vertex_ids is None else np.unique(vertex_ids)
        visible = np.ones(len(P), bool)
        visible[ids] = self._camera_visible(P[ids])
        shadowing = np.zeros((len(P), 9), np.float32)
        if shadows:
            offset = 1e-4 * float(np.ptp(P, axis=0).max())
            shadowing[ids] = self._shadowing(P[ids], n[ids], offset)
        return Occlusion(visible[None], shadowing[None])

    def _camera_visible(self, P: np.ndarray) -> np.ndarray:
        dist = np.linalg.norm(P, axis=1)
        d = P / np.maximum(dist, 1e-12)[:, None]
        ray = mi.Ray3f(mi.Point3f(0.0), mi.Vector3f(np.ascontiguousarray(d.T)))
        pi = self._scene.ray_intersect_preliminary(ray, coherent=False)
        t = np.where(np.array(pi.is_valid()), np.array(pi.t), np.inf)
        # A hit nearer than 0.1 % of the distance is another surface in front of the vertex.
        return (t > dist * (1 - 1e-3)) & (P[:, 2] < 0)

    def _shadowing(self, P: np.ndarray, n: np.ndarray, offset: float) -> np.ndarray:
        N, K = len(P), self.rays
        lane = dr.arange(mi.UInt32, N * K)
        v, k = lane // K, lane % K
        def gather(array: np.ndarray, index: mi.UInt32, dims: int) -> list:
            flat = mi.Float(np.ascontiguousarray(array, dtype=np.float32).ravel())
            return [dr.gather(mi.Float, flat, index * dims + d) for d in range(dims)]

        normal = dr.normalize(mi.Vector3f(*gather(n, v, 3)))
        origin = mi.Point3f(*gather(P, v, 3))
        w = mi.Frame3f(normal).to_world(
            mi.warp.square_to_cosine_hemisphere(mi.Point2f(*gather(self._square, k, 2))))
        # Leave the surface along the normal by a small fraction of the mesh size (`offset`):
        # a ray from the vertex itself would hit the triangles around it at t = 0. Opaque, so
        # that a new value does not compile a new kernel.
        ray = mi.Ray3f(origin + normal * dr.opaque(mi.Float, offset), w)
        blocked = mi.Float(self._scene.ray_test(ray))
        dr.eval(blocked, w)  # trace once; the reductions below read the result
        # T~ - Y(n) = -(pi / A_l) mean_k (1 - V_k) Y(w_k) + (the estimate of (pi / A_l)
        # mean_k Y(w_k) minus its exact value Y(n)): the second part is quadrature noise of
        # the open sky, dropped, so that an unoccluded vertex has exactly zero shadowing.
        Y = sh_basis(w.x, w.y, w.z)
        sums = [dr.block_sum(blocked * Yb, K) for Yb in Y]
        dr.eval(*sums)
        lost = np.stack([np.array(b) for b in sums], -1) / K
        return (-lost / GAMMA_PER_RADIANCE).astype(np.float32)
