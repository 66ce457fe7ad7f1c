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

With one bounce of interreflection (given the per-vertex albedo), the light the face reflects
onto itself adds to the irradiance: a blocked direction w_k sees the face at a point h of
albedo rho(h) and normal n(h), whose radiance is rho(h) sum_b gamma_b T~_b(h) (the decoder's
own shading with h's shadows, interpolated from its triangle's vertices; no second bounce),
so per channel T~_cb gains mean_k [h_k front-facing] rho_c(h_k) T~_b(h_k) (cosine-weighted
sampling again; a back face reflects nothing, as Mitsuba's one-sided diffuse BSDF).

`Occlusion` holds, per vertex, the camera visibility (a ray from the camera centre reaches the
vertex: the z-buffer test the point integrator cannot do by backface culling alone) and the
*correction* T~_cb - Y_b(n) per channel c, the part of the transfer that the unoccluded model
lacks (shadows, negative; the bounce, positive). The decoder shades with
sum_b gamma_cb (Y_b(n) + correction_cb). Both are computed by Mitsuba ray casts
against the current mesh and held constant while the code changes a little (within one
Gauss-Newton step, as visibility is in thesis ch. 2.2.3): the derivative through Y_b(n) and
everything else stays exact, only the change of the occlusion itself is not differentiated.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..backend import device_array, dr, mi
from ..lighting import GAMMA_PER_RADIANCE, sh_basis


def camera_visible(scene: mi.Scene, points: np.ndarray, centre: np.ndarray | None = None,
                   forward: np.ndarray | None = None) -> np.ndarray:
    """(M,) True where the point (M, 3) lies in front of the camera and the ray from the
    camera centre reaches it on the scene's surface: a hit nearer than 0.1 % of its distance
    is another surface in front of it. `centre` and `forward` (the viewing direction) are the
    camera's in the points' frame; by default the view frame's (origin, -z)."""
    c = np.zeros(3, np.float32) if centre is None else np.asarray(centre, np.float32)
    f = np.array([0.0, 0.0, -1.0]) if forward is None else np.asarray(forward, np.float64)
    P = np.asarray(points, dtype=np.float32) - c
    dist = np.linalg.norm(P, axis=1)
    d = P / np.maximum(dist, 1e-12)[:, None]
    # The centre enters the kernel as opaque values: literals would compile it anew per pose.
    ray = mi.Ray3f(mi.Point3f(*(dr.opaque(mi.Float, float(a)) for a in c)),
                   mi.Vector3f(*(device_array(mi.Float, d[:, k]) for k in range(3))))
    pi = scene.ray_intersect_preliminary(ray, coherent=False)
    t = np.where(np.array(pi.is_valid()), np.array(pi.t), np.inf)
    return (t > dist * (1 - 1e-3)) & (P @ f > 0)


# Vertex moves below this keep a `RayMesh`'s BVH (float32 rounding of a posed face: ~1e-4 mm).
POSITION_TOLERANCE_MM = 1e-3


class RayMesh:
    """One mesh topology in a Mitsuba scene, for ray casts at changing vertex positions.

    `set_positions` rebuilds Mitsuba's BVH (25-60 ms on ICT) only when a vertex moved by more
    than POSITION_TOLERANCE_MM: a solver's step that changes the pose alone, or a fit's
    render and its texture's visibility of the same vertices posed once in Dr.Jit and once in
    numpy, share one build."""

    def __init__(self, triangles: np.ndarray, n_vertices: int, name: str):
        from . import path

        zeros = np.zeros((n_vertices, 3))
        self.scene = mi.load_dict({"type": "scene",
                                   "face": path.mesh(zeros, triangles, zeros + 0.5, name=name)})
        self._params = mi.traverse(self.scene)
        self._positions = None  # what the BVH holds

    def set_positions(self, P: np.ndarray) -> None:
        """The mesh's vertices (N, 3), in whatever frame its rays are cast."""
        P = np.ascontiguousarray(P, dtype=np.float32)
        if self._positions is not None and self._positions.shape == P.shape and \
                np.abs(P - self._positions).max() <= POSITION_TOLERANCE_MM:
            return
        self._params["face.vertex_positions"] = mi.Float(P.ravel())
        self._params.update()
        self._positions = P


@dataclass(frozen=True)
class Occlusion:
    """Per-vertex visibility of one or more images (B of them), view frame.

    camera_visible: (B, N) bool, the camera sees the vertex (not hidden by the face);
    correction: (B, N, 3, 9) float32, T~_cb - Y_b(n) per channel in the code's gamma units,
    or None for camera visibility alone (no shadows: the shading reads no zeros)."""

    camera_visible: np.ndarray
    correction: np.ndarray | None

    @staticmethod
    def stack(items: list[Occlusion]) -> Occlusion:
        """One Occlusion of several images' (all with a correction, or none)."""
        corrections = [o.correction for o in items]
        return Occlusion(np.concatenate([o.camera_visible for o in items]),
                         None if corrections[0] is None else np.concatenate(corrections))

    @cached_property
    def _device(self) -> tuple[mi.Bool, mi.Float | None]:
        return (device_array(mi.Bool, self.camera_visible),
                None if self.correction is None else device_array(mi.Float, self.correction))

    def device_arrays(self) -> tuple[mi.Bool, mi.Float | None]:
        """Flat Dr.Jit arrays for the decoder: visibility (B N,), correction (B N 3 9,) or
        None; copied to the device once per occlusion, not at each of a step's evaluations."""
        return self._device


class OcclusionCaster:
    """Ray casts against one mesh topology (a model's triangles) at changing vertex
    positions: `occlusion(positions_cv, normals_cv)` gives the `Occlusion` of one image.

    rays: directions per vertex (stratified cosine-weighted samples; 64 give a standard error
    of about 0.03 on band 0 of a half-occluded vertex); `seed` fixes them, so that a refresh
    at an unchanged mesh gives the same values (no noise enters a Gauss-Newton energy
    comparison)."""

    def __init__(self, triangles: np.ndarray, n_vertices: int, rays: int = 64, seed: int = 0):
        side = max(int(round(np.sqrt(rays))), 1)
        self.rays = side * side
        self._mesh = RayMesh(triangles, n_vertices, "occluder")
        self._triangles = mi.UInt32(np.ascontiguousarray(triangles, np.uint32).ravel())
        # Stratified samples of the unit square, jittered once: the same pattern every call.
        rng = np.random.default_rng(seed)
        i, j = np.meshgrid(np.arange(side), np.arange(side), indexing="ij")
        jitter = rng.random((2, side, side))
        self._square = np.stack([(i + jitter[0]) / side, (j + jitter[1]) / side], -1) \
            .reshape(-1, 2).astype(np.float32)

    def occlusion(self, positions: np.ndarray, normals: np.ndarray,
                  shadows: bool = True, vertex_ids: np.ndarray | None = None,
                  albedo: np.ndarray | None = None,
                  to_camera: tuple[np.ndarray, np.ndarray] | None = None) -> Occlusion:
        """Occlusion of the mesh at these positions (N, 3) with unit normals (N, 3), given in
        the OpenCV camera frame or, with `to_camera` = (R, t), in a frame that p = R v + t maps
        into it (e.g. the model's, so that a change of pose alone keeps the BVH);
        `shadows=False` gives no correction (visibility only); per-vertex `albedo`
        (N, 3) adds one bounce of interreflection. `vertex_ids` casts rays from those
        vertices only (the others keep visible and uncorrected): what a solver's sampled
        lanes read.

        The rays are cast in the mesh's own frame; the SH basis is evaluated at their
        directions in the view frame, where the code's light lives."""
        R, t = (np.eye(3), np.zeros(3)) if to_camera is None else to_camera
        to_view = (np.diag([1.0, -1.0, -1.0]) @ R).astype(np.float32)  # OpenCV -> view frame
        P = np.asarray(positions, np.float32)
        n = np.asarray(normals, np.float32)
        self._mesh.set_positions(P)
        ids = np.arange(len(P)) if vertex_ids is None else np.unique(vertex_ids)
        visible = np.ones(len(P), bool)
        # the camera's centre and viewing direction (OpenCV +z) in the mesh's frame
        visible[ids] = camera_visible(self._mesh.scene, P[ids], -R.T @ t, R.T @ [0.0, 0.0, 1.0])
        if not shadows:
            return Occlusion(visible[None], None)
        correction = np.zeros((len(P), 3, 9), np.float32)
        offset = 1e-4 * float(np.ptp(P, axis=0).max())
        if albedo is None:
            correction[ids] = self._correction(P[ids], n[ids], offset, to_view)
        else:  # the bounce reads every vertex's own shadows at its hit points
            correction[:] = self._correction(P, n, offset, to_view)
            correction[ids] += self._correction(P[ids], n[ids], offset, to_view, n,
                                                albedo, correction[:, 0])
        return Occlusion(visible[None], correction[None])

    def _correction(self, P: np.ndarray, n: np.ndarray, offset: float, to_view: np.ndarray,
                    normals: np.ndarray | None = None, albedo: np.ndarray | None = None,
                    shadows: np.ndarray | None = None) -> np.ndarray:
        """(M, 3, 9) at the M points P with normals n (the mesh's frame, `to_view` (3, 3)
        rotates it into the view frame): the shadows, or with `albedo` (N, 3) only the
        bounce, whose hit points shade with the mesh's vertex `normals` (N, 3) and `shadows`
        (N, 9)."""
        N, K = len(P), self.rays
        lane = dr.arange(mi.UInt32, N * K)
        v, k = lane // K, lane % K
        def gather(array: np.ndarray, index: mi.UInt32, dims: int) -> list:
            flat = device_array(mi.Float, array)
            return [dr.gather(mi.Float, flat, index * dims + d) for d in range(dims)]

        normal = dr.normalize(mi.Vector3f(*gather(n, v, 3)))
        origin = mi.Point3f(*gather(P, v, 3))
        w = mi.Frame3f(normal).to_world(
            mi.warp.square_to_cosine_hemisphere(mi.Point2f(*gather(self._square, k, 2))))
        # Leave the surface along the normal by a small fraction of the mesh size (`offset`):
        # a ray from the vertex itself would hit the triangles around it at t = 0. Opaque, so
        # that a new value does not compile a new kernel.
        ray = mi.Ray3f(origin + normal * dr.opaque(mi.Float, offset), w)
        if albedo is not None:  # the bounce reads the closest hit's triangle
            hit = self._mesh.scene.ray_intersect_preliminary(ray, coherent=False)
            dr.eval(w, hit.t, hit.prim_index, hit.prim_uv)  # trace once
            return self._bounce(hit, w, K, to_view, normals, albedo,
                                shadows).astype(np.float32)
        # The shadows need only whether anything is hit: Embree's any-hit test stops at the
        # first triangle it finds (0.8x the time of the closest-hit search).
        blocked = mi.Float(self._mesh.scene.ray_test(ray, coherent=False))
        dr.eval(blocked, w)  # trace once: each block sum below evaluates its input anew
        # T~ - Y(n) = -(pi / A_l) mean_k (1 - V_k) Y(w_k) + (the estimate of (pi / A_l)
        # mean_k Y(w_k) minus its exact value Y(n)): the second part is quadrature noise of
        # the open sky, dropped, so that an unoccluded vertex has exactly zero shadowing.
        wv = _rotate(to_view, w)
        Y = sh_basis(wv.x, wv.y, wv.z)
        sums = [dr.block_sum(blocked * Yb, K) for Yb in Y]
        dr.eval(*sums)
        lost = np.stack([np.array(b) for b in sums], -1) / K
        shadow = -lost / GAMMA_PER_RADIANCE  # (M, 9)
        return np.repeat(shadow[:, None, :], 3, axis=1).astype(np.float32)

    def _bounce(self, hit, w: mi.Vector3f, K: int, to_view: np.ndarray, normals: np.ndarray,
                albedo: np.ndarray, shadows: np.ndarray) -> np.ndarray:
        """(M, 3, 9) mean_k [front-facing hit] rho_c(h_k) (Y_b(n(h_k)) + shadows_b(h_k)): the
        light of one bounce off the face (the hit point shadowed), per unit of gamma."""
        valid = hit.is_valid()
        tri = dr.select(valid, hit.prim_index, 0)
        u, v = hit.prim_uv.x, hit.prim_uv.y
        corners = [dr.gather(mi.UInt32, self._triangles, tri * 3 + k) for k in range(3)]
        bary = [1.0 - u - v, u, v]

        def interpolate(values: np.ndarray) -> list:
            dims = values.shape[1]
            flat = device_array(mi.Float, values)
            return [sum(b * dr.gather(mi.Float, flat, c * dims + d)
                        for b, c in zip(bary, corners, strict=True)) for d in range(dims)]

        nh = dr.normalize(mi.Vector3f(*interpolate(normals)))
        front = valid & (dr.dot(nh, w) < 0)  # the hit's front side faces the vertex
        rho = interpolate(albedo)
        nv = _rotate(to_view, nh)
        Yh = [Yb + Sb for Yb, Sb in zip(sh_basis(nv.x, nv.y, nv.z), interpolate(shadows),
                                         strict=True)]
        sums = [[dr.block_sum(dr.select(front, rho[c] * Yb, 0.0), K) for Yb in Yh]
                for c in range(3)]
        dr.eval(*[x for row in sums for x in row])  # one kernel for the 27 sums
        return np.stack([np.stack([np.array(x) for x in row], -1) for row in sums], 1) / K


def _rotate(M: np.ndarray, w: mi.Vector3f) -> mi.Vector3f:
    """M w for a (3, 3) matrix whose entries enter the kernel as opaque values: a new pose
    compiles no new kernel."""
    m = [[dr.opaque(mi.Float, float(M[i, j])) for j in range(3)] for i in range(3)]
    return mi.Vector3f(*(m[i][0] * w.x + m[i][1] * w.y + m[i][2] * w.z for i in range(3)))
