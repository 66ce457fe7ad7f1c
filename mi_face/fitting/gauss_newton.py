"""Opt: analysis-by-synthesis by Gauss-Newton / Levenberg-Marquardt (thesis ch. 4.8).

The energy of eq. 4.7 is written as a sum of squares F(x)^T F(x) (eq. 4.11), each term's rows
read from its one definition in `losses`: per visible (sampled) vertex the colour residual
`losses.color_residuals` scaled by `losses.irls_row_scale` (sqrt(w_photo / |V| / (2 C_i)),
C_i = ||I(u_i(x_old)) - c_i(x_old)||: the factor 2, not in eq. 4.11, makes the square a
majoriser of the l2,1 norm that touches it with the same gradient at x_old, so the term keeps
its weight beside the others), per landmark sqrt(w_land) `losses.landmark_residuals`, and the
prior rows sqrt(w_reg factor) of each code entry (`losses.prior_factors`). The Jacobian of the
residuals is taken by forward-mode AD through the same functions, so changing a term's
definition changes the direction Opt steps in, not only the energy its step test evaluates.

The Jacobian is exact but for one deliberate change: where the geometric columns read the
image's gradient dI/du (a vertex moving across the image sees another colour), it is taken
from the image smoothed by a Gaussian of `gradient_sigma` px (default 1 px, `OptSettings`),
a scale-space derivative as image alignment uses it. The bilinear interpolant's own gradient
is a difference of two pixels: on a path-traced or photographed image its noise is as large
as the shading's gradient, and as it enters J^T J squared it stiffens the shape directions and
stalls Opt (measured in docs/notes/fitting-log.md). The residuals and the step test keep the
image as it is, so a step is still taken only if the true energy decreases.

Lighting and albedo columns are closed-form (the colour is linear in
both); the geometric columns (identity, expression, pose) come from forward-mode AD of the
point integrator's per-vertex part, split at each lane's position v and unnormalised normal m:
the shading's derivatives with respect to (v, m) and the pose entries from one pass over a
few copies of the lanes, and d(v, m) along every basis row from one pass over the one-ring
geometry alone (copy p moves its vertices along row p, V + t E_p with a unit tangent on
t = 0, gathered inside the kernel), chained per lane (`benchmarks/opt_step.py` times it).
J^T J and J^T F
are then dense BLAS products and the damped normal equations
(J^T J + lambda diag(J^T J)) d = -J^T F are solved by Cholesky; a step is taken only if the true
(l2,1) energy decreases, otherwise lambda grows tenfold.
"""

from __future__ import annotations

import time

import numpy as np

from .. import losses
from ..backend import device_array, dr, mi
from ..camera import Camera, pose_to_camera
from ..data.images import gaussian_blur
from ..energy import Energy, Lanes, LaneSampler
from ..geometry import MODEL_TO_OPENCV, one_ring_slots
from ..integrators.point import PointIntegrator, code_tensor, shade_vertices, vertex_geometry
from ..integrators.transfer import Occlusion, OcclusionCaster
from ..losses import LossWeights, bilinear, foreshortening, image_tensor
from .problem import OPT_PHASES, OPT_WEIGHTS, Observation, OptResult, StepLog, landmark_lanes_args
from .robust import robust_lane_weights

# Forward-mode flags that keep the tangents of targets other targets depend on (uv feeds the
# sampled colour, v the normal m); the default clears them as interior nodes (to zero).
KEEP_INTERIOR = dr.ADFlag.ClearEdges | dr.ADFlag.ClearInput


def normal_equations(J: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(J^T J, J^T F) of one image's block. J^T J is formed in single precision, as J's
    entries are (Dr.Jit's float32 values): half the time of the double product (7 against 15
    ms for ICT's 6461 x 199), and its rounding, about 1e-6 of an entry, is far below the
    prior's diagonal; the solve itself is in double precision."""
    J32 = J.astype(np.float32)
    return (J32.T @ J32).astype(np.float64), J.T @ F


class GaussNewton:
    """Opt for one model and camera (see the module docstring)."""

    def __init__(self, model, camera: Camera, weights: LossWeights = OPT_WEIGHTS,
                 samples: int | None = 2000, seed: int = 0, visibility: str = "off",
                 robust: bool = False, gradient_sigma: float = 0.0,
                 foreshortening: bool = False):
        self.robust = robust  # Cauchy lane weights on the photometric term (fitting/robust.py)
        self.foreshortening = foreshortening  # lane weights by view cosine (losses)
        self.gradient_sigma = gradient_sigma  # px, the image gradient's scale in J (above)
        self._gradient_images = []  # the last run's (image, its gradient image)
        self.model, self.camera, self.w = model, camera, weights
        self.integ = PointIntegrator(model)
        self.energy = Energy(model, camera, weights, device_model=self.integ.dm)
        self.layout = model.layout()
        self.sampler = LaneSampler(model.face_vertices, samples, seed)
        # Visibility-aware shading (integrators/transfer.py): "camera" visibility and, with
        # "shadows", the face's own shadows, with "bounce" also the light it reflects onto
        # itself, recomputed at the start of every step and held constant within it.
        self.visibility = visibility
        self.caster = None if visibility == "off" else \
            OcclusionCaster(model.triangles, model.n_vertices)
        # The shape columns' tables (`_shape_columns`): one rings and the basis per vertex.
        dm = self.integ.dm
        self._rings = one_ring_slots(dm.corners_np)
        self._basis_by_vertex = np.ascontiguousarray(
            dm.shape_basis.numpy().reshape(-1, model.n_vertices, 3).transpose(1, 2, 0))

    def occlusion(self, x: np.ndarray, lanes: Lanes) -> Occlusion | None:
        """The occlusion of the face at code x at the vertices of `lanes` (None without
        visibility)."""
        if self.caster is None:
            return None
        # Rays are cast against the mesh at zero pose (the model frame with the camera's
        # axes, M v exactly: M = MODEL_TO_OPENCV flips signs), posed by to_camera: a step
        # that changes the pose alone (Opt's first stage) keeps the occluder's BVH.
        s = self.layout.slices()
        unposed = x.copy()
        unposed[s["rotation"]], unposed[s["translation"]] = 0.0, 0.0
        r = self.integ.render(code_tensor(self.layout, unposed), self.camera)
        c = self.layout.split(x)
        R, t = pose_to_camera(c.rotation, c.translation)
        return self.caster.occlusion(
            np.array(r.position).T, np.array(r.normal).T,
            shadows=self.visibility != "camera", vertex_ids=lanes.vertex_ids,
            albedo=np.array(r.albedo).T if self.visibility == "bounce" else None,
            to_camera=(R @ MODEL_TO_OPENCV.T, t))

    def gradient_image(self, image: np.ndarray, x: np.ndarray) -> mi.TensorXf:
        """What the geometric columns read dI/du from (the module docstring): `image`
        smoothed by `gradient_sigma` px over the face's box at code x (the face area of the
        mean shape projected under x's pose, grown by a quarter of its size), the rest of
        the photo as it is: the lanes never leave the box, and a face a tenth of the photo's
        size costs a hundredth of the blur."""
        if self.gradient_sigma <= 0:
            return image_tensor(image)
        c = self.layout.split(x)
        uv = self.camera.project_posed(self.model.mean_shape[self.sampler.candidates],
                                       c.rotation, c.translation)
        lo, hi = uv.min(0), uv.max(0)
        H, W = image.shape[:2]
        size = np.array([W, H])
        x0, y0 = np.clip(np.floor(lo - 0.25 * (hi - lo)), 0, size).astype(int)
        x1, y1 = np.clip(np.ceil(hi + 0.25 * (hi - lo)), 0, size).astype(int)
        out = np.array(image, dtype=np.float32)
        if x1 > x0 and y1 > y0:
            r = int(np.ceil(3 * self.gradient_sigma))  # the kernel's reach: read beyond the box
            a0, b0 = max(x0 - r, 0), max(y0 - r, 0)
            smooth = gaussian_blur(out[b0:min(y1 + r, H), a0:min(x1 + r, W)],
                                   self.gradient_sigma)
            out[y0:y1, x0:x1] = smooth[y0 - b0:y1 - b0, x0 - a0:x1 - a0]
        return image_tensor(out)

    # -- pieces ----------------------------------------------------------------------------
    def lanes(self, obs: Observation, x: np.ndarray) -> Lanes:
        """This iteration's lanes at code x: a fresh sample of the face area plus the
        landmarks' (their confidence in the face's frame at x, `landmark_lanes_args`)."""
        return self.sampler.draw(1, *landmark_lanes_args(self.model, obs, self.w, self.camera,
                                                         x))

    def lane_weights(self, x: np.ndarray, target, lanes: Lanes,
                     occlusion: Occlusion | None = None) -> np.ndarray | None:
        """(1, S) data weights of the photometric term at x on these lanes: the robust ones
        times the foreshortening (`losses.foreshortening`), each when on; None when neither."""
        if not (self.robust or self.foreshortening):
            return None
        ids = lanes.vertex_ids[0]
        r = self.integ.render(code_tensor(self.layout, x), self.camera, ids[None],
                              occlusion=occlusion)
        w = np.ones(len(ids))
        if self.robust:
            observed = bilinear(target, r.uv, dr.zeros(mi.UInt32, len(ids)))
            w = robust_lane_weights(np.array(observed - r.color).T, np.array(r.visible))
        if self.foreshortening:
            w = w * np.array(foreshortening(r))
        return w[None]

    def energy_of(self, x: np.ndarray, target, lanes: Lanes,
                  occlusion: Occlusion | None = None,
                  lane_weights: np.ndarray | None = None) -> float:
        return float(self.energy.value(x[None], target, lanes.vertex_ids,
                                       lanes.landmark_targets, occlusion, lane_weights)[0])

    def linearise(self, x: np.ndarray, target: mi.TensorXf, lanes: Lanes, free: np.ndarray,
                  prior_parts=("alpha", "delta", "beta"),
                  irls_scale: np.ndarray | None = None, occlusion: Occlusion | None = None,
                  lane_weights: np.ndarray | None = None, gradient_target=None):
        """(F (M,), J (M, P)) at x: residuals and their Jacobian over the free entries, exact
        but for the image gradient, read from `gradient_target` (default `target`: exact).

        Lighting and albedo enter the colour linearly, so their columns are closed-form
        (-r_c Y_b(n) and -s_c E_r[k]); the geometric columns (shape, expression, pose) by
        forward-mode AD (`_geometric_columns`; no basis product is recomputed).
        `irls_scale` (S,) replaces the IRLS row scaling of x (for finite-difference checks);
        the scaling used is stored in `self.last_scale`. `occlusion` (held constant) adds
        camera visibility and shadows to the shading."""
        ids = lanes.vertex_ids[0]
        lay, s, S = self.layout, self.layout.slices(), len(ids)
        N, dm = self.model.n_vertices, self.integ.dm
        r0 = self.integ.render(code_tensor(lay, x), self.camera, ids[None],
                               occlusion=occlusion)
        # Each term's rows from its one definition in `losses`: the photometric residuals
        # scaled by their IRLS weights, the landmark residuals, the prior's entries.
        d0 = np.array(losses.color_residuals(target, r0.uv, r0.color,
                                             dr.zeros(mi.UInt32, S))).T
        vis0 = np.array(r0.visible)
        scale = losses.irls_row_scale(d0, vis0, self.w.photo, self.w.eps,
                                      None if lane_weights is None else lane_weights[0]) \
            if irls_scale is None else irls_scale
        self.last_scale = scale
        lm = lanes.landmark_targets
        J_lm = 0 if lm is None else lm.per_image
        M_photo = 3 * S
        J = np.zeros((M_photo + 2 * J_lm, len(free)))
        F = [(scale[:, None] * d0).T.ravel()]
        col = {int(k): i for i, k in enumerate(free)}

        # Closed-form columns: gamma (channel-major c * 9 + b) and albedo.
        albedo = np.array(r0.albedo).T
        shading = np.array(r0.shading).T
        n = np.array(r0.normal).T * [1, -1, -1]  # view frame
        from ..lighting import sh_basis_np

        Y = np.repeat(sh_basis_np(n)[:, None], 3, 1)  # (S, 3, 9) the transfer per channel
        if occlusion is not None and occlusion.correction is not None:
            Y = Y + occlusion.correction[0][ids]
        for c in range(3):
            for b in range(9):
                k = s["gamma"].start + 9 * c + b
                if k in col:
                    J[c * S:(c + 1) * S, col[k]] = -scale * albedo[:, c] * Y[:, c, b]
        beta_cols = [k for k in range(s["beta"].start, s["beta"].stop) if k in col]
        if beta_cols:
            Er = dm.albedo_basis.numpy().reshape(dm.n_alb, N, 3)
            sub = Er[np.array(beta_cols) - s["beta"].start][:, ids]  # (Kb, S, 3)
            for c in range(3):
                J[c * S:(c + 1) * S, [col[k] for k in beta_cols]] = \
                    (-scale * shading[:, c])[:, None] * sub[:, :, c].T

        # Geometric columns by forward-mode AD over copies.
        geo = [k for k in free if s["alpha"].start <= k < s["delta"].stop
               or s["rotation"].start <= k < s["translation"].stop]
        if geo:
            self._geometric_columns(x, target if gradient_target is None else gradient_target,
                                    ids, geo, scale, lm, J, col, S, occlusion)
        if lm is not None:
            targets = lanes.landmark_targets
            r = losses.landmark_residuals(dr.gather(mi.Point2f, r0.uv, targets.lanes),
                                          targets.uv, targets.confidence, self.camera.width)
            F.append(np.sqrt(self.w.land) * np.array(r).ravel())  # x rows, then y rows
        # Prior rows on the free shape / albedo / expression entries.
        prior = np.zeros(lay.size)
        factor = losses.prior_factors(self.w)
        for part in prior_parts:
            prior[s[part]] = np.sqrt(self.w.reg * factor[part])
        pf = prior[free]
        keep = pf > 0
        F.append(pf[keep] * x[free][keep])
        return np.concatenate(F), np.concatenate([J, np.diag(pf)[keep]], 0)

    def _geometric_columns(self, x, target, ids, geo, scale, lm, J, col, S, occlusion):
        """The shape and pose columns of J (see `linearise`), by the chain rule through each
        lane's position v and unnormalised one-ring normal m (`point.vertex_geometry`):

            dF/dk = dF/d(v, m) d(v, m)/dk  (a shape column),   dF/dk directly (a pose column).

        One forward-mode pass over 6 + n_pose copies of the S lanes evaluates the terms'
        residuals as `losses` defines them (`color_residuals`, `landmark_residuals` of the
        landmark lanes `lm`) and gives their local derivatives dF/d(v, m) and the pose
        columns; d(v, m)/dk along every basis row is written out (`_shape_columns`). The
        shading is not re-run per mode: a shape column costs the one-ring gathers of one
        basis row, not the whole decoder."""
        lay, s = self.layout, self.layout.slices()
        dm = self.integ.dm
        k_shape = dm.n_id + dm.n_exp
        xf = x.astype(np.float32)
        V0 = dm.shape_mean.numpy()[0]
        if k_shape:
            V0 = V0 + xf[s["alpha"].start:s["alpha"].start + k_shape] @ \
                dm.shape_basis.numpy()
        V0_dev = device_array(mi.Float, V0)
        R0 = dm.albedo_mean.numpy()[0]
        if dm.n_alb:
            R0 = R0 + xf[s["beta"]] @ dm.albedo_basis.numpy()
        geo = np.asarray(geo)
        shape_cols = geo[geo < s["delta"].stop]
        pose_cols = geo[geo >= s["delta"].stop]
        n_local = 6 if len(shape_cols) else 0
        C = n_local + len(pose_cols)  # copies: tangents on v (3), m (3), then pose entries
        vid = device_array(mi.UInt32, ids)
        zero = dr.zeros(mi.UInt32, S)
        v, m = vertex_geometry(V0_dev, vid, zero, dm.incidence, dm.corners, dm.triangles, 1, S,
                               dm.max_valence, 0)
        dr.eval(v, m)
        # The copies' inputs are made on the device from S-sized arrays: a large array
        # uploaded from numpy per call had a varying alignment, and each alignment compiled
        # the kernel anew (0.6 s).
        lane = dr.arange(mi.UInt32, C * S)
        copy = lane // S
        v_c, m_c = (mi.Vector3f(*(dr.gather(mi.Float, dr.detach(a[k]), lane % S)
                                  for k in range(3))) for a in (v, m))
        code = dr.arange(mi.UInt32, C * lay.size)
        X = dr.gather(mi.Float, device_array(mi.Float, x), code % lay.size)
        tx = np.full(C, -1)  # the code entry each pose copy carries a tangent on
        tx[n_local:] = pose_cols
        dr.enable_grad(v_c, m_c, X)
        for k in range(n_local):
            dr.set_grad((v_c if k < 3 else m_c)[k % 3], dr.select(copy == k, 1.0, 0.0))
        dr.set_grad(X, dr.select(mi.Int32(code % lay.size) == dr.gather(
            mi.Int32, device_array(mi.Int32, tx), code // lay.size), 1.0, 0.0))
        out = shade_vertices(v_c, dr.normalize(m_c), device_array(mi.Float, R0), X,
                             dr.gather(mi.UInt32, vid, lane % S), copy,
                             self.camera, lay, C, S, 0,
                             occlusion=None if occlusion is None else
                             (*occlusion.device_arrays(), 0))  # every copy is the one image
        diff = losses.color_residuals(target, out["uv"], out["color"],
                                      dr.zeros(mi.UInt32, C * S))
        res = [diff.x, diff.y, diff.z]
        if lm is not None:  # the landmark lanes of every copy
            J_lm = lm.per_image
            at = dr.arange(mi.UInt32, C * J_lm)
            pick = (at // J_lm) * S + dr.gather(mi.UInt32, lm.lanes, at % J_lm)
            r_lm = losses.landmark_residuals(
                dr.gather(mi.Point2f, out["uv"], pick), dr.gather(mi.Point2f, lm.uv, at % J_lm),
                dr.gather(mi.Float, lm.confidence, at % J_lm), self.camera.width)
            res += [r_lm.x, r_lm.y]
        dr.forward_to(*res, flags=KEEP_INTERIOR)
        # One kernel for all tangents: read one at a time, each would re-run the whole
        # forward pass (measured: three 19 ms kernels instead of one).
        grads = [dr.grad(r) for r in res]
        dr.eval(*grads)
        cols = [col[int(k)] for k in (*shape_cols, *pose_cols)]
        G = np.stack([np.array(g).reshape(C, S) for g in grads[:3]]).transpose(2, 0, 1)
        D = self._columns(V0, ids, shape_cols - s["alpha"].start, G, n_local)  # S, 3, P
        for c in range(3):
            J[c * S:(c + 1) * S, cols] = scale[:, None] * D[:, c]
        if lm is not None:
            lanes = np.array(lm.lanes).astype(np.int64)
            G = np.stack([np.array(g).reshape(C, J_lm) for g in grads[3:]]).transpose(2, 0, 1)
            D = self._columns(V0, ids[lanes], shape_cols - s["alpha"].start, G, n_local)
            for c in range(2):
                J[3 * S + c * J_lm:3 * S + (c + 1) * J_lm, cols] = np.sqrt(self.w.land) * D[:, c]

    def _columns(self, V0: np.ndarray, ids: np.ndarray, modes: np.ndarray, G: np.ndarray,
                 n_local: int) -> np.ndarray:
        """(L, O, P) the derivatives of O residuals of L lanes on vertices `ids` along the
        shape modes `modes`, then the pose entries, from their tangents G (L, O, C) over the
        copies (6 local ones on (v, m) when there are shape modes, then one per pose
        entry)."""
        D = np.empty((len(ids), G.shape[1], len(modes) + G.shape[2] - n_local))
        D[:, :, len(modes):] = G[:, :, n_local:]
        if len(modes):
            D[:, :, :len(modes)] = self._shape_columns(V0.reshape(-1, 3), ids, modes,
                                                       G[:, :, :6])
        return D

    def _shape_columns(self, V0: np.ndarray, ids: np.ndarray, modes: np.ndarray,
                       local: np.ndarray) -> np.ndarray:
        """(S, O, P): O residuals' derivatives along the P basis rows `modes` at the S lanes
        on vertices `ids`, from `local` (S, O, 6), their derivatives w.r.t. the lane's
        position v and unnormalised one-ring normal m, at the positions V0 (N, 3).

        With m = sum over the incident faces (v, a, c) of (p_a - v) x (p_c - v), moving the
        vertices by dp changes it by sum_u w_u x dp_u over the ring (v itself and its
        neighbours u), with w_a -= p_c - v, w_c += p_a - v and w_v += (p_c - v) - (p_a - v)
        per face (w_v is 0 inside a closed ring). So, with a . (w x e) = e . (a x w),

            dF_o/dk = E_k[v] . dF_o/dv + sum_u E_k[u] . (dF_o/dm x w_u),

        an (O x 3U) by (3U x P) product per lane with the basis rows of its ring's vertices;
        lanes are grouped by ring size U, so no padding is multiplied."""
        ring, size, slot = self._rings
        S, U, O = len(ids), ring.shape[1], local.shape[1]
        V0 = np.asarray(V0, np.float32)
        v = V0[ids]
        corner = self.integ.dm.corners_np[ids]  # (S, D, 2) the faces (v, a, c)
        used = corner[..., 0] >= 0
        e = np.where(used[..., None, None], V0[np.maximum(corner, 0)] - v[:, None, None], 0.0)
        ea, ec = e[:, :, 0], e[:, :, 1]
        # w_u: each face adds -(p_c - v) at its corner a's ring entry, p_a - v at c's (an
        # unused face slot adds its zeros to entry 0, which is set after)
        entry = (np.arange(S)[:, None, None] * U + np.maximum(slot[ids], 0)) * 3
        w = np.bincount((entry[..., None] + np.arange(3)).ravel(),
                        np.stack([-ec, ea], 2).ravel(), S * U * 3).reshape(S, U, 3)
        w[:, 0] = (ec - ea).sum(1)
        # q_u = dF/dm x w_u (S, O, U, 3), plus dF/dv at the lane's own vertex (u = 0)
        a = local[:, :, None, 3:].astype(np.float32)
        w = w[:, None].astype(np.float32)
        q = np.empty((S, O, U, 3), np.float32)
        for k in range(3):
            i, j = (k + 1) % 3, (k + 2) % 3
            q[..., k] = a[..., i] * w[..., j] - a[..., j] * w[..., i]
        q[:, :, 0] += local[:, :, :3]
        basis = self._basis_by_vertex  # (N, 3, K)
        out = np.empty((S, O, basis.shape[2]), np.float32)
        for u in np.unique(size[ids]):
            at = np.flatnonzero(size[ids] == u)
            E = np.take(basis, ring[ids[at], :u], axis=0).reshape(len(at), 3 * u, -1)
            out[at] = np.matmul(q[at, :, :u].reshape(len(at), O, 3 * u), E)
        return out if len(modes) == out.shape[2] and (modes == np.arange(len(modes))).all() \
            else out[:, :, modes]

    def _project(self, x: np.ndarray) -> np.ndarray:
        if self.model.expression_kind == "blendshape":
            s = self.layout.slices()["delta"]
            x = x.copy()
            x[s] = np.clip(x[s], 0.0, 1.0)
        return x

    # -- the solver ------------------------------------------------------------------------
    def run(self, x0, obs, iterations: int = 5, stage: str = "all", lam: float = 1e-3,
            progress=None) -> OptResult:
        """Damped Gauss-Newton from x0 over the parts of `stage` ("pose", "all", or a tuple
        of code part names).

        x0 and obs may be lists (several images of one person): identity and albedo are then
        shared (one unknown each, one prior), expression, pose and light are per image.
        Returns OptResult with x (size,) or (B, size) to match the input."""
        t0 = time.perf_counter()
        single = not isinstance(obs, (list, tuple))
        obs = [obs] if single else list(obs)
        X = np.atleast_2d(np.asarray(x0, dtype=np.float64)).copy()
        B = len(obs)
        s = self.layout.slices()
        parts = OPT_PHASES[stage] if isinstance(stage, str) else tuple(stage)
        label = stage if isinstance(stage, str) else "+".join(stage)
        shared = [p for p in ("alpha", "beta") if p in parts] if B > 1 else []
        own = [p for p in parts if p not in shared]
        idx = lambda ps: np.concatenate(  # noqa: E731
            [np.arange(s[p].start, s[p].stop) for p in ps] or [np.zeros(0, int)]).astype(int)
        sh, ow = idx(shared), idx(own)
        n_sh, n_ow = len(sh), len(ow)
        free = np.concatenate([sh, ow])  # per image, in the order of its Jacobian columns
        targets = [image_tensor(o.image) for o in obs]
        gradient_targets = targets
        if self.gradient_sigma > 0:
            # The previous run's serve the same image objects again (Opt's pose and full
            # stages smooth a photo once; an array changed in place is not seen).
            kept = {id(im): (im, g) for im, g in self._gradient_images}
            self._gradient_images = [
                kept[id(o.image)] if id(o.image) in kept and kept[id(o.image)][0] is o.image
                else (o.image, self.gradient_image(o.image, x))
                for o, x in zip(obs, X, strict=True)]
            gradient_targets = [g for _, g in self._gradient_images]
        X = np.stack([self._project(x) for x in X])
        out = OptResult(x=X)

        def total(Xc, lanes, occ, pw) -> float:
            return sum(self.energy_of(Xc[b], targets[b], lanes[b], occ[b], pw[b])
                       for b in range(B))

        def held(X, lanes):
            """What a step holds constant: occlusion and robust lane weights per image."""
            occ = [self.occlusion(x, ln) for x, ln in zip(X, lanes, strict=True)]
            return occ, [self.lane_weights(X[b], targets[b], lanes[b], occ[b])
                         for b in range(B)]

        lanes = [self.lanes(o, x) for o, x in zip(obs, X, strict=True)]
        occ, pw = held(X, lanes)
        e = total(X, lanes, occ, pw)
        out.energies.append(e)
        for it in range(iterations):
            ts = time.perf_counter()
            rows_F, blocks = [], []
            for b in range(B):
                prior = [p for p in ("alpha", "delta", "beta") if p in own or b == 0]
                F, J = self.linearise(X[b], targets[b], lanes[b], free, prior,
                                      occlusion=occ[b], lane_weights=pw[b],
                                      gradient_target=gradient_targets[b])
                rows_F.append(F)
                blocks.append(J)
            # Global unknowns: shared entries once, then each image's own entries.
            n = n_sh + B * n_ow
            JtJ, JtF = np.zeros((n, n)), np.zeros(n)
            for b, J in enumerate(blocks):
                cols = np.concatenate([np.arange(n_sh), n_sh + b * n_ow + np.arange(n_ow)])
                A, g = normal_equations(J, rows_F[b])
                JtJ[np.ix_(cols, cols)] += A
                JtF[cols] += g
            D = np.diag(JtJ).copy()
            D[D <= 0] = 1e-12
            accepted = False
            for _ in range(6):
                try:
                    # Cholesky (numpy's: scipy.linalg's import cost a cold fit 0.3 s)
                    L = np.linalg.cholesky(JtJ + lam * np.diag(D))
                    step = np.linalg.solve(L.T, np.linalg.solve(L, -JtF))
                except np.linalg.LinAlgError:
                    lam *= 10
                    continue
                trial = X.copy()
                for b in range(B):
                    trial[b, sh] += step[:n_sh]
                    trial[b, ow] += step[n_sh + b * n_ow: n_sh + (b + 1) * n_ow]
                    trial[b] = self._project(trial[b])
                e_new = total(trial, lanes, occ, pw)
                if np.isfinite(e_new) and e_new < e:
                    X, e, accepted = trial, e_new, True
                    lam = max(lam / 10, 1e-7)
                    break
                lam *= 10
            out.energies.append(e)
            out.steps.append(StepLog(e, lam, accepted, time.perf_counter() - ts))
            if progress:
                progress(f"    Opt[{label}] {it + 1}/{iterations}: energy {e:.5f}"
                         f"{'' if accepted else ' (no decrease)'}")
            if not accepted or it == iterations - 1:
                break
            # Fresh samples, occlusion and robust weights for the next step.
            lanes = [self.lanes(o, x) for o, x in zip(obs, X, strict=True)]
            occ, pw = held(X, lanes)
            e = total(X, lanes, occ, pw)
        out.x = X[0] if single else X
        out.seconds = time.perf_counter() - t0
        return out
