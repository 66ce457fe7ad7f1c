"""Initialisation from 2D landmarks: pose, then identity and expression, with sliding contours.

As eos does (Huber et al. 2016), but for the perspective camera of mi_face: the landmark
vertices of the model are fitted to the detected iBUG points by regularised non-linear least
squares (MAP under a Gaussian detection noise of `sigma_px` and the model's unit prior),

    min  sum_j c_j ||u_kj(x) - s_j||^2 / sigma_px^2 + ||alpha||^2 + ||delta||^2,

first over the pose alone from a few yaw starts (the best one wins), then over pose, identity
and expression together. With `warm=True` the given code's pose, identity and expression are the
start instead (an encoder's prediction, MoFA + Opt): the pose search is skipped unless the warm
fit is poor (reprojection RMS above WARM_FALLBACK of the landmarks' spread), when the cold fit
is tried too and the better one wins. The 17 jaw landmarks slide (thesis ch. 5.5.1): between
solves, each takes whichever of its contour-candidate vertices projects closest to the detection
under the current pose. Blendshape expressions are kept in [0, 1].
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass

import numpy as np

from ..camera import Camera, pose_to_camera
from ..errors import LandmarkError
from .problem import model_landmark_vertices

N_CONTOUR = 17
# A warm start whose fit leaves a reprojection RMS above this share of the landmarks' spread
# (their mean distance from their centroid, ~40 px for a face 240 px tall) is retried cold.
WARM_FALLBACK = 0.05


# A landmark set whose points spread less than this (px, mean distance from their centroid)
# or lie on a line is no face's; points farther outside the image than this share of its size
# are dropped before the fit; after it, points whose residual exceeds OUTLIER_SIGMAS times the
# robust residual scale (at least sigma_px) are dropped and the fit repeated.
MIN_SPREAD_PX = 4.0
MIN_ASPECT = 0.05
OUTSIDE_MARGIN = 0.5
OUTLIER_SIGMAS = 6.0
# A landmark fit whose RMS exceeds this share of the landmarks' spread (and 3 sigma_px) explains
# no face: measured, exact or 2 px-noisy landmarks of faces 96-240 px tall end at 0.02-0.17 of
# it, the same points in a random order at 0.8-0.9.
MAX_RMS_SHARE = 0.4


@dataclass
class LandmarkFit:
    """Per point J = the 68, followed by the dense points when the fit had them."""

    code: object  # Code with pose, alpha, delta set
    vertices: np.ndarray  # (J,) model vertex per landmark (-1 where unused)
    rms_px: float  # reprojection RMS over the used landmarks
    used: np.ndarray  # (J,) bool
    residual_px: np.ndarray  # (J,) reprojection distance, NaN where unused
    dropped: np.ndarray | None = None  # (J,) bool: outliers the robust fit left out


@dataclass(frozen=True)
class TemporalPrior:
    """A random-walk prior on a video's pose and expression, sum_t ||(x_t - x_t-1) / step||^2,
    as it reaches one frame: the rows (delta - delta_n) / delta_step, (rotation - rotation_n) /
    rotation_step and (translation - translation_n) / translation_step for each neighbouring
    frame's code in `codes` (the previous frame's; in a smoothing sweep the next one's too, so
    that the frame's solve is a Gauss-Seidel step of the clip's whole energy). Each step is the
    frame-to-frame change that counts as one standard deviation (expression in prior units,
    radians, mm); `fitting.video.VideoSettings` has a talking head's at 25-30 frames/s."""

    codes: tuple
    delta_step: float
    rotation_step: float
    translation_step: float

    def rows(self, p: np.ndarray, k_id: int) -> np.ndarray:
        """The prior's residuals at parameters p = (rotation, translation, alpha[:k_id],
        delta)."""
        return np.concatenate([np.concatenate([(p[:3] - c.rotation) / self.rotation_step,
                                               (p[3:6] - c.translation) / self.translation_step,
                                               (p[6 + k_id:] - c.delta) / self.delta_step])
                               for c in self.codes])

    def jacobian(self, size: int, k_id: int) -> np.ndarray:
        n_exp = size - 6 - k_id
        J = np.zeros((6 + n_exp, size))
        J[:3, :3] = np.eye(3) / self.rotation_step
        J[3:6, 3:6] = np.eye(3) / self.translation_step
        J[6:, 6 + k_id:] = np.eye(n_exp) / self.delta_step
        return np.concatenate([J] * len(self.codes))


def projection_jacobian(camera: Camera, P: np.ndarray) -> np.ndarray:
    """(n, 2, 3) d(u, v)/dP of the pinhole projection at camera-frame points P (n, 3)."""
    z = np.maximum(P[:, 2], 1e-3)
    J = np.zeros((len(P), 2, 3))
    J[:, 0, 0], J[:, 0, 2] = camera.fx / z, -camera.fx * P[:, 0] / z ** 2
    J[:, 1, 1], J[:, 1, 2] = camera.fy / z, -camera.fy * P[:, 1] / z ** 2
    return J


def slide_contour(model, camera: Camera, V: np.ndarray, rotation, translation,
                  pts: np.ndarray, vertices: np.ndarray) -> np.ndarray:
    """Per jaw landmark, the contour candidate that projects closest to its detection."""
    out = vertices.copy()
    cand = model.contour_candidates
    if cand.size == 0:
        return out
    for k in range(min(N_CONTOUR, cand.shape[0])):
        c = cand[k][cand[k] >= 0]
        if c.size == 0 or vertices[k] < 0:
            continue
        uv = camera.project_posed(V[c], rotation, translation)
        out[k] = c[np.argmin(np.linalg.norm(uv - pts[k], axis=1))]
    return out


def contour_landmark_vertices(model, camera: Camera, code, pts: np.ndarray,
                              confidence: np.ndarray) -> np.ndarray:
    """(68,) landmark vertices for the detections `pts` at the pose and shape of `code`: the
    model's where the confidence is positive (else -1), the jaw slid as in the landmark
    stage. What Opt uses when no landmark stage ran before it."""
    vertices = model_landmark_vertices(model, confidence)
    V = model.shape(code.alpha, code.delta)
    return slide_contour(model, camera, V, code.rotation, code.translation, pts, vertices)


def fit_landmarks(model, camera: Camera, pts: np.ndarray, confidence: np.ndarray,
                  sigma_px: float = 2.0, iterations: int = 3, shape: bool = True,
                  code=None, warm: bool = False, dense=None, identity: np.ndarray | None = None,
                  temporal: TemporalPrior | None = None,
                  identity_prior: np.ndarray | None = None) -> LandmarkFit:
    """Pose (and identity + expression) from 68 detected landmarks; see the module docstring.

    `code` carries the other parts (albedo, light) through; with `warm` its pose, identity and
    expression start the solve. `dense` (`problem.DensePoints`) adds a dense detector's
    points at their fixed vertices, each weighted by its inverse variance relative to
    `sigma_px`. `identity` (n_id,) holds the identity at a value found elsewhere (a video's,
    fitted over many frames) and fits pose and expression alone; `temporal` adds its prior
    towards the previous frame (`TemporalPrior`); `identity_prior` (n_id,) moves the identity
    prior's mean from the mean face to it (||alpha - identity_prior||^2: an encoder's
    prediction as the prior, MoFA's estimate refined by the landmarks)."""
    layout = model.layout()
    if warm and code is None:
        raise ValueError("a warm start needs the code to start from")
    start = copy.deepcopy(code) if warm else None  # for the cold fallback
    code = code or layout.default()
    pts68, conf68 = pts, confidence
    vertices = model_landmark_vertices(model, confidence)
    if dense is not None:
        vertices = np.concatenate([vertices, np.where(dense.weight > 0, dense.vertices, -1)])
        pts = np.concatenate([pts, dense.uv])
        confidence = np.concatenate([confidence, dense.confidence_at(sigma_px)])
    used = vertices >= 0
    if used.sum() < 6:
        raise LandmarkError(f"only {int(used.sum())} usable landmarks (the model defines "
                            f"{int((model.landmarks >= 0).sum())}); at least 6 are needed")
    w = np.sqrt(confidence) / sigma_px
    k_id, k_exp = model.n_id if shape and identity is None else 0, model.n_exp if shape else 0
    fixed_alpha = np.zeros(model.n_id) if identity is None else np.asarray(identity, np.float64)
    prior_mean = np.zeros(k_id + k_exp)
    if identity_prior is not None and k_id:
        prior_mean[:k_id] = np.asarray(identity_prior, np.float64)[:k_id]
    lo = np.full(6 + k_id + k_exp, -np.inf)
    hi = np.full(6 + k_id + k_exp, np.inf)
    if model.expression_kind == "blendshape":
        lo[6 + k_id:], hi[6 + k_id:] = 0.0, 1.0

    rows: dict = {}

    def basis_rows(ids):
        """Mean and basis rows of the landmark vertices, gathered once per vertex set (the
        solver evaluates the same set a few hundred times between contour updates)."""
        key = ids.tobytes()
        if key not in rows:
            rows.clear()
            mean = model.mean_shape[ids].astype(np.float64)
            if identity is not None:  # the held identity joins the mean
                mean = mean + np.tensordot(fixed_alpha, model.id_basis[:, ids], 1)
            rows[key] = (mean,
                         model.id_basis[:k_id, ids].astype(np.float64),
                         model.exp_basis[:k_exp, ids].astype(np.float64))
        return rows[key]

    def coefficients(p):
        alpha = fixed_alpha.copy()
        delta = np.zeros(model.n_exp)
        alpha[:k_id], delta[:k_exp] = p[6:6 + k_id], p[6 + k_id:]
        return alpha, delta

    def shape_of(p, ids):
        alpha, delta = coefficients(p)
        V, Bid, Bexp = basis_rows(ids)
        if k_id:
            V = V + np.tensordot(alpha[:k_id], Bid, 1)
        if k_exp:
            V = V + np.tensordot(delta[:k_exp], Bexp, 1)
        return V, alpha, delta

    def residuals(p, ids):
        V, _, _ = shape_of(p, ids)
        uv = camera.project_posed(V, p[:3], p[3:6])
        r = ((uv - pts[used]) * w[used, None]).ravel()
        extra = [] if temporal is None else [temporal.rows(p, k_id)]
        return np.concatenate([r, p[6:] - prior_mean, *extra])

    def jacobian(p, ids, pose_only=False):
        """Analytic in translation and the shape coefficients; in the three angles the chain
        rule through central differences of the rotation matrix alone. `pose_only`: the
        landmark rows' six pose columns."""
        V, _, _ = shape_of(p, ids)
        R, t = pose_to_camera(p[:3], p[3:6])
        P = V @ R.T + t
        n = len(ids)
        n_temporal = 0 if temporal is None or pose_only else (6 + k_exp) * len(temporal.codes)
        dudP = projection_jacobian(camera, P) * w[used, None, None]
        J = np.zeros((2 * n, 6) if pose_only else (2 * n + len(p) - 6 + n_temporal, len(p)))
        J[: 2 * n, 3:6] = dudP.reshape(2 * n, 3)
        if k_id + k_exp and not pose_only:
            Bk = np.concatenate(basis_rows(ids)[1:]) @ R.T  # (K, n, 3) rotated modes
            J[: 2 * n, 6:] = np.einsum("nij,knj->nik", dudP, Bk).reshape(2 * n, -1)
            J[2 * n:2 * n + len(p) - 6, 6:] = np.eye(len(p) - 6)
        if n_temporal:
            J[2 * n + len(p) - 6:] = temporal.jacobian(len(p), k_id)
        for a in range(3):
            h = np.zeros(3)
            h[a] = 1e-6
            dR = (pose_to_camera(p[:3] + h, p[3:6])[0] -
                  pose_to_camera(p[:3] - h, p[3:6])[0]) / 2e-6
            J[: 2 * n, a] = np.einsum("nij,nj->ni", dudP, V @ dR.T).ravel()
        return J

    def pose_residuals(q, rest, ids):
        p = np.concatenate([q, rest])
        V, _, _ = shape_of(p, ids)
        uv = camera.project_posed(V, p[:3], p[3:6])
        return ((uv - pts[used]) * w[used, None]).ravel()

    def pose_jacobian(q, rest, ids):
        return jacobian(np.concatenate([q, rest]), ids, pose_only=True)

    ids = vertices[used]
    if warm:
        p = np.concatenate([code.rotation, code.translation, code.alpha[:k_id],
                            code.delta[:k_exp]]).astype(np.float64)
    else:
        p = _pose_search(model, camera, pts, used, ids, pose_residuals, pose_jacobian,
                         6 + k_id + k_exp)
    for _ in range(max(1, iterations)):
        Vall = model.shape(*coefficients(p))
        vertices = slide_contour(model, camera, Vall, p[:3], p[3:6], pts, vertices)
        ids = vertices[used]
        if shape:
            p = least_squares_in_box(residuals, jacobian, p, lo, hi, args=(ids,))
        else:
            p[:6] = least_squares_in_box(pose_residuals, pose_jacobian, p[:6], -np.inf,
                                         np.inf, args=(p[6:], ids))
    _, alpha, delta = shape_of(p, ids)
    code.rotation, code.translation = p[:3].copy(), p[3:6].copy()
    code.alpha, code.delta = alpha, delta
    V, _, _ = shape_of(p, ids)
    err = np.linalg.norm(camera.project_posed(V, p[:3], p[3:6]) - pts[used], axis=1)
    residual = np.full(len(pts), np.nan)
    residual[used] = err
    fit = LandmarkFit(code=code, vertices=np.where(used, vertices, -1),
                      rms_px=float(np.sqrt(np.mean(err ** 2))), used=used, residual_px=residual)
    if warm and temporal is None and fit.rms_px > WARM_FALLBACK * _spread(pts[used]):
        # A start in the wrong basin (an encoder off its training distribution): the cold
        # search from the mean face, and the better of the two fits. Not for a video frame
        # tied to its neighbours: they are the start, and the cold fit, compared by its
        # reprojection alone, would win by dropping the prior (measured: on small faces in
        # profile every frame fell back, and the prior did nothing).
        cold = fit_landmarks(model, camera, pts68, conf68, sigma_px, iterations, shape, start,
                             dense=dense, identity=identity, identity_prior=identity_prior)
        fit = min(fit, cold, key=lambda f: f.rms_px)
    return fit


def least_squares_in_box(fun, jac, p0: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                         args: tuple = (), iterations: int = 50,
                         ftol: float = 1e-8) -> np.ndarray:
    """argmin ||fun(p, *args)||^2 over the box lo <= p <= hi by Levenberg-Marquardt (jac:
    the dense Jacobian of fun, same arguments) with an active set: a variable at a bound
    whose gradient points out of the box is held there for the step, the others take the
    damped Gauss-Newton step (J^T J + lambda diag(J^T J)) d = -J^T r, clipped into the box
    and taken only if it lowers the cost. Stops when an accepted step lowers the cost by
    less than `ftol` of it, or when no step does.

    It replaces scipy's trust-region reflective solver (and MINPACK's LM in the pose search),
    which reached the same minima on these small dense problems (about 300 x 160) through
    many more Python-level calls: the astronaut's ICT landmark fit took 0.77 s with them and
    takes 0.16 s with this.
    """
    p = np.clip(np.asarray(p0, dtype=np.float64), lo, hi)
    r = fun(p, *args)
    cost, lam = float(r @ r), 1e-3
    for _ in range(iterations):
        J = jac(p, *args)
        g, H = J.T @ r, J.T @ J
        free = ~(((p <= lo) & (g > 0)) | ((p >= hi) & (g < 0)))
        if not free.any():
            break  # every variable pressed against its bound: a minimum in the box
        Hf, gf = H[np.ix_(free, free)], g[free]
        d = np.maximum(np.diag(Hf), 1e-12 * max(float(np.diag(Hf).max(initial=0.0)), 1.0))
        while lam < 1e12:
            step = np.zeros_like(p)
            step[free] = np.linalg.solve(Hf + lam * np.diag(d), -gf)
            q = np.clip(p + step, lo, hi)
            rq = fun(q, *args)
            cq = float(rq @ rq)
            if cq < cost:
                break
            lam *= 10.0
        else:
            break  # no step lowers the cost: a minimum (to the damping's resolution)
        converged = cost - cq <= ftol * cost
        p, r, cost, lam = q, rq, cq, max(lam / 10.0, 1e-12)
        if converged:
            break
    return p


def check_landmark_set(pts: np.ndarray, confidence: np.ndarray, where: str = "landmarks"):
    """Refuse a set of landmarks that no face makes: all at one place, or on a line."""
    used = np.asarray(confidence) > 0
    P = np.asarray(pts, np.float64)[used]
    spread = _spread(P) if len(P) else 0.0
    if spread < MIN_SPREAD_PX:
        raise LandmarkError(f"{where}: the landmarks are degenerate (they spread {spread:.2f} "
                            f"px around their centre, a face's spread at least {MIN_SPREAD_PX:g})")
    s = np.linalg.svd(P - P.mean(0), compute_uv=False)
    if s[-1] < MIN_ASPECT * s[0]:
        raise LandmarkError(f"{where}: the landmarks are degenerate (they lie on a line)")


def fit_landmarks_robust(model, camera: Camera, pts: np.ndarray, confidence: np.ndarray,
                         sigma_px: float = 2.0, code=None, warm: bool = False,
                         rounds: int = 3, where: str = "landmarks", dense=None,
                         identity: np.ndarray | None = None,
                         temporal: TemporalPrior | None = None,
                         identity_prior: np.ndarray | None = None) -> LandmarkFit:
    """`fit_landmarks` that survives outliers: a degenerate set is refused, points far outside
    the image are left out, then after each fit the points whose residual exceeds
    OUTLIER_SIGMAS times the robust residual scale (1.4826 x the median, at least sigma_px)
    are left out and the fit repeated. On landmarks without outliers it is `fit_landmarks`.
    With `dense` points the 68 and the dense points are screened alike (`LandmarkFit` arrays
    cover both). `identity` and `temporal` are `fit_landmarks`'."""
    n68 = len(pts)
    confidence = np.array(confidence, dtype=np.float64)
    dense_weight = None if dense is None else np.array(dense.weight, dtype=np.float64)

    def joined(a68, a_dense):
        return a68 if dense is None else np.concatenate([a68, a_dense])

    every = joined(np.asarray(pts, np.float64), None if dense is None else dense.uv)
    weight = joined(confidence, dense_weight)
    margin = OUTSIDE_MARGIN * np.array([camera.width, camera.height])
    far = np.any((every < -margin) |
                 (every > np.array([camera.width, camera.height]) + margin), 1)
    dropped = far & (weight > 0)
    if (weight > 0).sum() - dropped.sum() < 6:
        raise LandmarkError(f"{where}: {int(dropped.sum())} of the landmarks lie far outside the "
                            f"{camera.width}x{camera.height} image; is this the right file?")

    def leave_out(mask):
        confidence[mask[:n68]] = 0.0
        if dense_weight is not None:
            dense_weight[mask[n68:]] = 0.0

    leave_out(dropped)
    check_landmark_set(every, joined(confidence, dense_weight), where)
    for _ in range(rounds):
        f = fit_landmarks(model, camera, pts, confidence, sigma_px, code=code, warm=warm,
                          dense=None if dense is None else
                          dataclasses.replace(dense, weight=dense_weight.copy()),
                          identity=identity, temporal=temporal,
                          identity_prior=identity_prior)
        r = f.residual_px
        scale = max(sigma_px, 1.4826 * float(np.nanmedian(r)))
        out = f.used & (r > OUTLIER_SIGMAS * scale)
        if not out.any() or f.used.sum() - out.sum() < 6:
            break
        leave_out(out)
        dropped |= out
    f.dropped = dropped
    spread = _spread(every[f.used])
    if f.rms_px > max(MAX_RMS_SHARE * spread, 3 * sigma_px):
        raise LandmarkError(f"{where}: the landmark fit leaves {f.rms_px:.1f} px RMS for "
                            f"landmarks that spread {spread:.1f} px: they do not look like a "
                            "face's 68 iBUG points (wrong order, image or file?)")
    return f


# The focal length as a free parameter of the landmark stage (`fit_focal`): the vertical
# fields of view searched, and the prior on log f around the camera's own focal length (a
# portrait lens at 25 degrees is the default camera, `fitting.inputs`): a factor of
# exp(0.5) = 1.65 either way is one standard deviation, so phone wide angles (60-70 degrees)
# and long portrait lenses (10-15 degrees) stay reachable where the landmarks ask for them.
FOCAL_FOV_DEG = (8.0, 90.0)
FOCAL_GRID = 12
FOCAL_LOG_SIGMA = 0.5


def fit_focal(model, camera: Camera, landmark_sets: list,
              sigma_px: float = 2.0) -> tuple[Camera, dict]:
    """The camera of these landmarks' images with its focal length fitted (its pixel aspect
    and principal point kept): the profile of the landmark stage's MAP energy over the focal
    length f, the landmarks' weighted squared reprojection error plus the shape prior of each
    image's own fit at that f (`fit_landmarks`, from the mean face), plus the prior
    (ln f - ln f0)^2 / FOCAL_LOG_SIGMA^2 around the camera's f0; a grid of FOCAL_GRID fields of
    view over FOCAL_FOV_DEG, then golden-section refinement around the best. `landmark_sets`:
    per image (points (68, 2), confidence (68,), dense points or None), one camera for all
    (one photographer's camera: the multi-image mode). The outliers the robust fit at f0
    drops stay out at every f, so every f explains the same points. Returns the camera and
    {"fov_y_deg", "f0_px", "f_px", "energy" (at f), "energy_f0"}."""
    sets = []
    for pts, conf, dense in landmark_sets:
        f0 = fit_landmarks_robust(model, camera, pts, conf, sigma_px, dense=dense)
        keep = ~f0.dropped
        conf = np.where(keep[:len(pts)], conf, 0.0)
        if dense is not None:
            dense = dataclasses.replace(dense, weight=np.where(keep[len(pts):], dense.weight,
                                                               0.0))
        sets.append((pts, conf, dense))

    def camera_at(f: float) -> Camera:
        return Camera(camera.width, camera.height, f, f * camera.fy / camera.fx, camera.cx,
                      camera.cy)

    energies: dict = {}  # log f -> the MAP energy

    def energy(log_f: float) -> float:
        # Each fit starts cold (the pose search from the mean face): started warm from a
        # neighbouring focal length's fit it ended in that fit's basin, and the profile kept
        # the start's focal length where the landmarks asked for another.
        cam = camera_at(float(np.exp(log_f)))
        total = ((log_f - np.log(camera.fx)) / FOCAL_LOG_SIGMA) ** 2
        for pts, conf, dense in sets:
            total += _map_energy(fit_landmarks(model, cam, pts, conf, sigma_px, dense=dense),
                                 conf, dense, sigma_px)
        energies[log_f] = float(total)
        return float(total)

    def log_f_of(fov: float) -> float:
        return float(np.log(0.5 * camera.height / np.tan(np.radians(fov) / 2)))

    log_f0 = float(np.log(camera.fx))
    energy(log_f0)
    grid = np.linspace(log_f_of(FOCAL_FOV_DEG[1]), log_f_of(FOCAL_FOV_DEG[0]), FOCAL_GRID)
    values = [energy(float(g)) for g in grid]
    k = int(np.argmin(values))
    lo, hi = float(grid[max(k - 1, 0)]), float(grid[min(k + 1, len(grid) - 1)])
    ratio = (np.sqrt(5) - 1) / 2  # golden section on [lo, hi]
    a, b = hi - ratio * (hi - lo), lo + ratio * (hi - lo)
    ea, eb = energy(a), energy(b)
    for _ in range(6):
        if ea < eb:
            hi, b, eb = b, a, ea
            a = hi - ratio * (hi - lo)
            ea = energy(a)
        else:
            lo, a, ea = a, b, eb
            b = lo + ratio * (hi - lo)
            eb = energy(b)
    best = min(energies, key=energies.get)
    cam = camera_at(float(np.exp(best)))
    return cam, {"fov_y_deg": float(np.degrees(2 * np.arctan(0.5 * camera.height / cam.fy))),
                 "f0_px": float(camera.fx), "f_px": float(cam.fx),
                 "energy_f0": energies[log_f0], "energy": energies[best]}


def _map_energy(fit: LandmarkFit, confidence: np.ndarray, dense, sigma_px: float) -> float:
    """The landmark stage's MAP energy of a fit: sum_j c_j ||u_j - s_j||^2 / sigma^2 over the
    used points (the 68, then the dense ones with their relative weights) plus the prior
    ||alpha||^2 + ||delta||^2, what `fit_landmarks` minimises."""
    c = confidence if dense is None else np.concatenate(
        [confidence, dense.confidence_at(sigma_px)])
    r = np.nan_to_num(fit.residual_px)
    return float((c[:len(r)] * r ** 2).sum() / sigma_px ** 2 +
                 (fit.code.alpha ** 2).sum() + (fit.code.delta ** 2).sum())


def _pose_search(model, camera: Camera, pts, used, ids, pose_residuals, pose_jacobian,
                 size: int):
    """Pose of the mean face from a few yaw starts (translation from the landmarks' spread);
    the parameter vector (size) with the best pose and zero shape."""
    V0 = model.mean_shape[ids].astype(np.float64)
    spread_3d = _spread(V0[:, :2])
    z = camera.fx * spread_3d / max(_spread(pts[used]), 1e-6)
    xy = (pts[used].mean(0) - [camera.cx, camera.cy]) * z / camera.fx
    rest = np.zeros(size - 6)
    best, best_cost = None, np.inf
    for yaw in np.radians([-50.0, 0.0, 50.0]):
        q = least_squares_in_box(pose_residuals, pose_jacobian,
                                 np.array([0.0, yaw, 0.0, xy[0], xy[1], z]), -np.inf, np.inf,
                                 args=(rest, ids))
        r = pose_residuals(q, rest, ids)
        if r @ r < best_cost:
            best, best_cost = q, float(r @ r)
    p = np.zeros(size)
    p[:6] = best
    return p


def _spread(points: np.ndarray) -> float:
    """Mean distance of points from their centroid (the size of a landmark set)."""
    return float(np.linalg.norm(points - points.mean(0), axis=1).mean())
