"""The MoFA energy and its gradient in one fused, frozen step: the hot loop of fitting and
training.

`PointIntegrator.render` + `losses.total` + `dr.backward` is the composable way to
differentiate anything with respect to the code. This module computes the same energy and its
gradient faster: the basis products run in BLAS outside Dr.Jit (V = A + E x, R = A_r + E_r
beta), the per-vertex part (normals, pose, projection, shading, bilinear lookup, robust loss
and its adjoint) is differentiated with respect to V, R and the per-image parameters only
(optionally as a `dr.freeze`-recorded sequence of kernels, see `Energy.__init__`), and the
gradient is assembled by the chain rule, dE/dx = dE/dx|direct + (dE/dV) E^T +
(dE/dR) E_r^T. Both paths give the same numbers (tests/test_energy.py); both evaluate the
one weighted sum `losses.energy`.

`LaneSampler` decides which vertices an evaluation visits, for every caller of the energy
(Opt, Adam, the dr.wrap decoder, the mesh-AE fit): a fresh random subset of the face area per
image (thesis eq. 4.13-4.14), then the landmark vertices, whose lanes the landmark term reads.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .backend import device_array, dr, mi, settings
from .camera import Camera
from .integrators.device_model import DeviceModel
from .integrators.point import PointRender, sample_vertices, shade_points
from .integrators.transfer import Occlusion
from .losses import LandmarkTargets, LossWeights, energy, image_tensor


@dataclass(frozen=True)
class Lanes:
    """One evaluation's lanes: `vertex_ids` (B, S) per image, the landmark vertices last, and
    the landmark term's targets on those lanes (None without landmarks)."""

    vertex_ids: np.ndarray
    landmark_targets: LandmarkTargets | None


class LaneSampler:
    """Draws the vertices of each evaluation: `samples` random candidates per image (all of
    them when `samples` is None or not smaller), followed by the landmark vertices."""

    def __init__(self, candidates: np.ndarray, samples: int | None = None, seed=0):
        self.candidates = np.asarray(candidates, dtype=np.int64)
        self.samples = samples
        self.reseed(seed)

    def reseed(self, seed) -> None:
        """Restart the random stream at `seed` (anything `np.random.default_rng` takes)."""
        self.rng = np.random.default_rng(seed)

    def draw(self, batch: int, landmark_vertices: np.ndarray | None = None,
             landmarks_uv: np.ndarray | None = None,
             confidence: np.ndarray | None = None) -> Lanes:
        """Lanes for `batch` images; `landmark_vertices` (J,) model vertex per landmark (-1
        where unused) shared by the batch, `landmarks_uv` (B, J, 2) px and `confidence`
        (B, J) their targets."""
        if self.samples is None or self.samples >= len(self.candidates):
            ids = np.broadcast_to(self.candidates, (batch, len(self.candidates)))
        else:
            ids = sample_vertices(self.candidates, batch, self.samples, self.rng)
        if landmark_vertices is None or landmarks_uv is None or confidence is None:
            return Lanes(ids, None)
        lv = np.asarray(landmark_vertices)
        used = lv >= 0
        J = int(used.sum())
        if J == 0:
            return Lanes(ids, None)
        ids = np.concatenate([ids, np.broadcast_to(lv[used], (batch, J))], 1)
        S = ids.shape[1]
        lanes = np.arange(batch)[:, None] * S + (S - J) + np.arange(J)
        uv = np.asarray(landmarks_uv, np.float32).reshape(batch, -1, 2)[:, used]
        conf = np.asarray(confidence, np.float32).reshape(batch, -1)[:, used]
        return Lanes(ids, LandmarkTargets.from_arrays(uv, conf, lanes))


class Energy:
    """E(x) = w_photo E_photo + w_reg E_reg (+ w_land E_land) for a batch of codes, per camera.

    `value_and_grad(X, target, vertex_ids, landmark_targets)` takes numpy codes X (B, size)
    and returns (energy (B,), gradient (B, size)), both numpy float32/float64. `freeze`
    records the kernels with `dr.freeze` (default: `backend.settings().freeze`).
    """

    def __init__(self, model, camera: Camera, weights: LossWeights | None = None,
                 device_model: DeviceModel | None = None, freeze: bool | None = None):
        self.model, self.camera, self.w = model, camera, weights or LossWeights()
        self.dm = device_model or DeviceModel(model)
        self.layout = self.dm.layout
        s = self.layout.slices()
        self.k0, self.b0 = s["alpha"].start, s["beta"].start
        self.k, self.kb = self.dm.n_id + self.dm.n_exp, self.dm.n_alb
        # The bases in numpy (views on the CPU, host copies from a GPU): the codes come and
        # the gradients go as numpy, and numpy's BLAS runs on one thread beside Dr.Jit's
        # pool (backend.py), where torch would cost a fit its 3 s import.
        self.E, self.A, self.Er, self.Ar = (a.numpy() for a in (
            self.dm.shape_basis, self.dm.shape_mean, self.dm.albedo_basis, self.dm.albedo_mean))
        # dr.freeze replays the recorded kernels without re-tracing (3.6 instead of 4.6 ms for
        # a 9.4k-vertex fwd+bwd), but in drjit 1.5 a replay aborted the process now and then
        # (a C++ abort, no message) once other renders had run in the same process. It is
        # therefore opt-in: MI_FACE_FREEZE=1.
        self.frozen = settings().freeze if freeze is None else freeze
        self._core = dr.freeze(self._core_impl) if self.frozen else self._core_impl

    # The per-vertex part (freezable): every Dr.Jit array is an argument, the ints are the
    # configuration.
    def _core_impl(self, V, R, x, target, vid, incidence, corners, triangles, lm_lanes, lm_uv,
                   lm_conf, occ_visible, occ_correction, lane_weights, B, S, H, W, n_landmarks,
                   occluded, weighted, with_grad):
        if with_grad:
            dr.enable_grad(V, R, x)
        N = self.model.n_vertices
        out = shade_points(V, R, x, vid, incidence, corners, triangles, self.camera,
                           self.layout, B, S, self.dm.max_valence, 3 * N if self.k else 0,
                           3 * N if self.kb else 0,
                           occlusion=(occ_visible, occ_correction, N) if occluded else None)
        render = PointRender(**out, vertex_ids=None, batch=B, per_image=S)
        xt = mi.TensorXf(x, shape=(B, self.layout.size))
        img = mi.TensorXf(target, shape=(B, H, W, 3))
        lm = LandmarkTargets(lm_lanes, lm_uv, lm_conf, n_landmarks) if n_landmarks else None
        e = energy(render, img, self.w, code=(xt, self.layout), landmark_targets=lm,
                   lane_weights=lane_weights if weighted else None)
        if not with_grad:
            dr.eval(e)
            return e, V, R, x
        dr.backward(dr.sum(e))
        return e, dr.grad(V), dr.grad(R), dr.grad(x)

    def value_and_grad(self, X: np.ndarray, target, vertex_ids: np.ndarray | None = None,
                       landmark_targets: LandmarkTargets | None = None,
                       occlusion: Occlusion | None = None,
                       lane_weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Energy per image and its gradient with respect to the codes X (B, size).

        target: (B, H, W, 3) images (numpy or Dr.Jit tensor); vertex_ids: (B, S) or None for
        all vertices; landmark_targets on those lanes (`LaneSampler.draw` makes both);
        occlusion: the B images' `transfer.Occlusion`, held constant; lane_weights (B, S):
        the photometric term's data weights on those lanes."""
        return self._evaluate(X, target, vertex_ids, landmark_targets, occlusion,
                              lane_weights, True)

    def value(self, X: np.ndarray, target, vertex_ids: np.ndarray | None = None,
              landmark_targets: LandmarkTargets | None = None,
              occlusion: Occlusion | None = None,
              lane_weights: np.ndarray | None = None) -> np.ndarray:
        """The energy per image alone (no AD graph, no backward pass): what a solver's
        step test needs. Arguments as `value_and_grad`."""
        return self._evaluate(X, target, vertex_ids, landmark_targets, occlusion,
                              lane_weights, False)

    def _evaluate(self, X, target, vertex_ids, landmark_targets, occlusion, lane_weights,
                  with_grad: bool):
        X = np.ascontiguousarray(np.atleast_2d(X), dtype=np.float32)
        B, N = X.shape[0], self.model.n_vertices
        V = self.A + X[:, self.k0:self.k0 + self.k] @ self.E if self.k else self.A
        R = self.Ar + X[:, self.b0:self.b0 + self.kb] @ self.Er if self.kb else self.Ar
        ids = np.tile(np.arange(N), B) if vertex_ids is None else np.asarray(vertex_ids)
        S = ids.size // B
        img = target if isinstance(target, mi.TensorXf) else image_tensor(target)
        _, H, W, _ = img.shape
        t = landmark_targets
        lm = (mi.UInt32(0), mi.Point2f(0, 0), mi.Float(0), 0) if t is None else \
            (t.lanes, t.uv, t.confidence, t.per_image)
        occ = (mi.Bool(True), mi.Float(0.0)) if occlusion is None else \
            occlusion.device_arrays()
        lw = mi.Float(1.0) if lane_weights is None else \
            device_array(mi.Float, lane_weights)
        e, gV, gR, gx = self._core(
            device_array(mi.Float, V), device_array(mi.Float, R),
            device_array(mi.Float, X), img.array, device_array(mi.UInt32, ids),
            self.dm.incidence, self.dm.corners, self.dm.triangles, lm[0], lm[1], lm[2], *occ,
            lw, B, S, H, W, lm[3], int(occlusion is not None), int(lane_weights is not None),
            int(with_grad))
        if not with_grad:
            return np.array(e, dtype=np.float64)
        g = np.array(gx).reshape(B, -1)
        if self.k:
            g[:, self.k0:self.k0 + self.k] += np.array(gV).reshape(B, -1) @ self.E.T
        if self.kb:
            g[:, self.b0:self.b0 + self.kb] += np.array(gR).reshape(B, -1) @ self.Er.T
        return np.array(e, dtype=np.float64), g

