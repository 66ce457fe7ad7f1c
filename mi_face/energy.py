"""The MoFA energy and its gradient in one fused, frozen step: the hot loop of fitting and
training.

`PointIntegrator.render` + `losses.total` + `dr.backward` is the composable way to
differentiate anything with respect to the code. This module computes the same energy and its
gradient faster: the basis products run in BLAS outside Dr.Jit (V = A + E x, R = A_r + E_r
beta), the per-vertex part (normals, pose, projection, shading, bilinear lookup, robust loss
and its adjoint) is differentiated with respect to V, R and the per-image parameters only
(optionally as a `dr.freeze`-recorded sequence of kernels, see `Energy.__init__`), and the
gradient is assembled by the chain rule, dE/dx = dE/dx|direct + (dE/dV) E^T +
(dE/dR) E_r^T. Both paths give the same numbers (tests/test_energy.py).
"""

from __future__ import annotations

import numpy as np

from .backend import dr, mi
from .camera import Camera
from .integrators.device_model import DeviceModel
from .integrators.point import PointRender, shade_points
from .losses import LossWeights, image_tensor, photometric, regulariser


class Energy:
    """E(x) = w_photo E_photo + w_reg E_reg (+ w_land E_land) for a batch of codes, per camera.

    `value_and_grad(X, target, vertex_ids, landmark_terms)` takes numpy codes X (B, size) and
    returns (energy (B,), gradient (B, size)), both numpy float32/float64.
    """

    def __init__(self, model, camera: Camera, weights: LossWeights | None = None,
                 device_model: DeviceModel | None = None):
        import torch

        self.model, self.camera, self.w = model, camera, weights or LossWeights()
        self.dm = device_model or DeviceModel(model)
        self.layout = self.dm.layout
        s = self.layout.slices()
        self.k0, self.b0 = s["alpha"].start, s["beta"].start
        self.k, self.kb = self.dm.n_id + self.dm.n_exp, self.dm.n_alb
        self.E = torch.from_dlpack(self.dm.shape_basis)
        self.A = torch.from_dlpack(self.dm.shape_mean)
        self.Er = torch.from_dlpack(self.dm.albedo_basis)
        self.Ar = torch.from_dlpack(self.dm.albedo_mean)
        # dr.freeze replays the recorded kernels without re-tracing (3.6 instead of 4.6 ms for
        # a 9.4k-vertex fwd+bwd), but in drjit 1.5 a replay aborted the process now and then
        # (a C++ abort, no message) once other renders had run in the same process. It is
        # therefore opt-in: MI_FACE_FREEZE=1.
        import os

        self.frozen = os.environ.get("MI_FACE_FREEZE", "0") == "1"
        self._core = dr.freeze(self._core_impl) if self.frozen else self._core_impl

    # The per-vertex part (freezable): every Dr.Jit array is an argument, the ints are the
    # configuration.
    def _core_impl(self, V, R, x, target, vid, incidence, corners, triangles, lm_lanes, lm_uv,
                   lm_conf, B, S, H, W, n_landmarks):
        dr.enable_grad(V, R, x)
        N = self.model.n_vertices
        out = shade_points(V, R, x, vid, incidence, corners, triangles, self.camera,
                           self.layout, B, S, self.dm.max_valence, 3 * N if self.k else 0,
                           3 * N if self.kb else 0)
        render = PointRender(**out, vertex_ids=None, batch=B, per_image=S)
        xt = mi.TensorXf(x, shape=(B, self.layout.size))
        img = mi.TensorXf(target, shape=(B, H, W, 3))
        e = self.w.photo * photometric(render, img, self.w.eps) + \
            self.w.reg * regulariser(xt, self.layout, self.w)
        if n_landmarks:
            u = dr.gather(mi.Point2f, dr.ravel(render.uv), lm_lanes)
            per = lm_conf * dr.squared_norm(u - lm_uv) / (self.camera.width ** 2)
            e = e + self.w.land * dr.block_sum(per, n_landmarks)
        dr.backward(dr.sum(e))
        return e, dr.grad(V), dr.grad(R), dr.grad(x)

    def value_and_grad(self, X: np.ndarray, target, vertex_ids: np.ndarray | None = None,
                       landmark_terms: tuple | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Energy per image and its gradient with respect to the codes X (B, size).

        target: (B, H, W, 3) images (numpy or Dr.Jit tensor); vertex_ids: (B, S) or None for
        all vertices; landmark_terms: (target_uv (B, J, 2), confidence (B, J), lanes (B, J))
        as for `losses.landmarks` (lanes index the rendered lanes of the whole batch)."""
        import torch

        X = np.ascontiguousarray(np.atleast_2d(X), dtype=np.float32)
        B, N = X.shape[0], self.model.n_vertices
        Xt = torch.from_numpy(X)
        V = self.A.addmm(Xt[:, self.k0:self.k0 + self.k], self.E) if self.k else self.A
        R = self.Ar.addmm(Xt[:, self.b0:self.b0 + self.kb], self.Er) if self.kb else self.Ar
        ids = np.tile(np.arange(N), B) if vertex_ids is None else np.asarray(vertex_ids)
        S = ids.size // B
        img = target if isinstance(target, mi.TensorXf) else image_tensor(target)
        _, H, W, _ = img.shape
        if landmark_terms is None:
            lm = (mi.UInt32(0), mi.Point2f(0, 0), mi.Float(0), 0)
        else:
            uv, conf, lanes = (np.asarray(a) for a in landmark_terms)
            J = lanes.shape[-1]
            lm = (mi.UInt32(lanes.ravel().astype(np.uint32)),
                  mi.Point2f(uv.reshape(-1, 2).T.astype(np.float32)),
                  mi.Float(conf.ravel().astype(np.float32)), J)
        e, gV, gR, gx = self._core(
            mi.Float(V.reshape(-1).numpy()), mi.Float(R.reshape(-1).numpy()),
            mi.Float(X.ravel()), img.array, mi.UInt32(ids.ravel().astype(np.uint32)),
            self.dm.incidence, self.dm.corners, self.dm.triangles, lm[0], lm[1], lm[2], B, S, H,
            W, lm[3])
        g = torch.from_dlpack(gx).reshape(B, -1).clone()
        if self.k:
            g[:, self.k0:self.k0 + self.k] += torch.from_dlpack(gV).reshape(B, -1) @ self.E.T
        if self.kb:
            g[:, self.b0:self.b0 + self.kb] += torch.from_dlpack(gR).reshape(B, -1) @ self.Er.T
        return np.array(e, dtype=np.float64), g.numpy()

