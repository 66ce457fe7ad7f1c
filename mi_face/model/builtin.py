"""The built-in face model: procedurally generated, deterministic, no downloaded data.

A synthetic demo model, not a statistical model of real people. Its purpose is to make every
part of mi_face run offline with a face-like topology and face-like variation; import a real
model (ICT-FaceKit, BFM, FLAME, Surrey) for research results.

Construction:
- Topology: a regular grid over azimuth (ear to ear, +-100 deg) and elevation (under the chin to
  the upper forehead) of a tapered ellipsoid ("egg" head), with the mouth cut open along one grid
  row (the row's vertices are doubled between the inner lip corners, so the lips meet at rest and
  part when the jaw opens).
- Shape: features are height fields over the frontal (x, y) plane added along +z, faded out by
  the base normal: nose (bridge, tip, alae, nostrils), eye sockets with eyeball and lids, brow
  ridge, cheekbones, lips, philtrum, chin. The 68 iBUG landmarks are grid vertices nearest to a
  canonical landmark layout (interior points) and on the frontal silhouette (jaw contour).
- Identity (sigma-scaled PCA): random faces from 28 anthropometric parameters (face width,
  height and depth, jaw width, chin, forehead, nose length/width/protrusion/bridge, eye spacing
  and size, socket depth, brows, lips, mouth width and height, cheekbones, cheeks, asymmetry)
  plus low-frequency random fields, reduced by PCA to `N_ID` modes.
- Expression: ARKit-style blendshapes built as displacement fields on the mean face (weight 1 =
  full expression; coefficient 1 = weight 1).
- Albedo: `mi_face.model.albedo`, the spectral skin model on landmark-anchored regions.
"""

from __future__ import annotations

import numpy as np

from .. import geometry
from .face_model import FaceModel
from .pca import sigma_scaled_pca
from .regions import contour_candidates, skin_and_face_regions

N_ID = 50
N_ALB = 20
N_ID_SAMPLES = 300
VERSION = 2  # also keys the cache, with the source of the construction

# Grid resolution (columns over azimuth, rows over elevation).
N_COLS = 121
N_ROWS = 111
AZIMUTH_DEG = 100.0
PHI_TOP_DEG, PHI_BOTTOM_DEG = 62.0, -84.0

# Base egg: semi-axes (mm) and centre depth; y = 0 at the eyes.
A, B, C = 76.0, 118.0, 98.0
CENTRE_Z, CENTRE_Y = -98.0, -8.0
MOUTH_Y = -70.0
MOUTH_HALF_WIDTH = 21.0

# Canonical iBUG layout of the interior landmarks 17..67 (x to the viewer's right, y up, mm).
_BROWS = [(-52, 10), (-44, 15), (-34, 17), (-24, 16), (-12, 13)]
_NOSE = [(0, 0), (0, -13), (0, -26), (0, -38), (-13, -46), (-7, -48), (0, -49), (7, -48),
         (13, -46)]
_EYE_R = [(-45, 0), (-36, 4.5), (-26, 4.5), (-17, 0), (-26, -4), (-36, -4)]
_EYE_L = [(17, 0), (26, 4.5), (36, 4.5), (45, 0), (36, -4), (26, -4)]
_LIPS_OUTER = [(-25, -70), (-16, -64), (-7, -62), (0, -63), (7, -62), (16, -64), (25, -70),
               (16, -78), (7, -81), (0, -82), (-7, -81), (-16, -78)]
_LIPS_INNER = [(-21, -70), (-8, -70), (0, -70), (8, -70), (21, -70), (8, -70), (0, -70),
               (-8, -70)]
CANONICAL_INTERIOR = np.array(
    _BROWS + [(-x, y) for x, y in _BROWS[::-1]] + _NOSE + _EYE_R + _EYE_L + _LIPS_OUTER
    + _LIPS_INNER, dtype=np.float64)  # rows are landmarks 17..67

ANTHROPOMETRY = (
    "face_width", "face_height", "face_depth", "lower_face_length", "jaw_width", "chin_forward",
    "chin_height", "forehead_slope", "nose_length", "nose_width", "nose_protrusion",
    "nose_bridge", "nose_tip_up", "eye_spacing", "eye_size", "eye_depth", "brow_ridge",
    "brow_height", "upper_lip", "lower_lip", "mouth_width", "mouth_height", "cheekbones",
    "cheek_fullness", "temple_width", "asymmetry", "face_tilt_depth", "nose_deviation")


# --------------------------------------------------------------------------------------------
# Topology
# --------------------------------------------------------------------------------------------
def _phi_grid() -> np.ndarray:
    """Elevation rows (top to bottom) with one row exactly at the mouth line."""
    phi_m = np.degrees(np.arcsin((MOUTH_Y - CENTRE_Y) / B))
    span = PHI_TOP_DEG - PHI_BOTTOM_DEG
    n_top = int(round((PHI_TOP_DEG - phi_m) / span * (N_ROWS - 1)))
    top = np.linspace(PHI_TOP_DEG, phi_m, n_top + 1)
    bottom = np.linspace(phi_m, PHI_BOTTOM_DEG, N_ROWS - n_top)[1:]
    return np.radians(np.concatenate([top, bottom])), n_top


def _topology():
    """Grid parameters (N, 2), triangles, and masks of the lower-lip copies and of the slit
    (both lips' vertices along the mouth opening)."""
    phi, mouth_row = _phi_grid()
    theta = np.radians(np.linspace(-AZIMUTH_DEG, AZIMUTH_DEG, N_COLS))
    TH, PH = np.meshgrid(theta, phi)  # (rows, cols)
    idx = np.arange(N_ROWS * N_COLS).reshape(N_ROWS, N_COLS)
    x_mouth = A * np.cos(phi[mouth_row]) * np.sin(theta) * _taper(MOUTH_Y)
    slit_cols = np.flatnonzero(np.abs(x_mouth) < MOUTH_HALF_WIDTH)
    dup = idx.size + np.arange(len(slit_cols))  # lower-lip copies of the slit vertices
    lower_row = idx[mouth_row].copy()
    lower_row[slit_cols] = dup
    tris = []
    for r in range(N_ROWS - 1):
        top = lower_row if r == mouth_row else idx[r]
        a, b = top[:-1], top[1:]
        c, d = idx[r + 1][:-1], idx[r + 1][1:]
        # Counter-clockwise seen from outside (+z): rows go down, columns go right.
        tris.append(np.stack([a, c, b], 1))
        tris.append(np.stack([b, c, d], 1))
    F = np.concatenate(tris)
    param = np.concatenate([np.stack([TH.ravel(), PH.ravel()], 1),
                            np.stack([theta[slit_cols], np.full(len(slit_cols),
                                                                phi[mouth_row])], 1)])
    lower = np.zeros(len(param), bool)
    lower[dup] = True
    slit = lower.copy()
    slit[idx[mouth_row, slit_cols]] = True
    return param, F, lower, slit


def _taper(y):
    """Width factor of the egg: full above the cheeks, narrowing to the chin."""
    t = np.clip((-np.asarray(y, dtype=np.float64) - 20.0) / 95.0, 0.0, 1.0)
    return 1.0 - 0.33 * t * t * (3 - 2 * t)


# --------------------------------------------------------------------------------------------
# Shape
# --------------------------------------------------------------------------------------------
def _bump(x, y, cx, cy, rx, ry, power=2.0):
    """Smooth bump of height 1 at (cx, cy) with radii (rx, ry); compact support."""
    d2 = ((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2
    return np.clip(1.0 - d2, 0.0, None) ** power


def _gauss(x, y, cx, cy, rx, ry):
    return np.exp(-0.5 * (((x - cx) / rx) ** 2 + ((y - cy) / ry) ** 2))


def _smoothstep(e0, e1, v):
    t = np.clip((v - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3 - 2 * t)


def _surface(param: np.ndarray, lower_lip: np.ndarray, p: dict[str, float]) -> np.ndarray:
    """Vertex positions (N, 3) for anthropometric parameters `p` (0 = the mean face).

    Parameters are in standard deviations; each one moves or reshapes a region at fixed grid
    positions, so vertex correspondence (and the landmarks) is kept across faces.
    """
    g = lambda k: p.get(k, 0.0)  # noqa: E731
    th, ph = param[:, 0], param[:, 1]
    # Base egg.
    a = A * (1 + 0.045 * g("face_width"))
    b = B * (1 + 0.035 * g("face_height"))
    c = C * (1 + 0.05 * g("face_depth"))
    y0 = B * np.sin(ph) + CENTRE_Y
    y = b * np.sin(ph) + CENTRE_Y
    y = np.where(y0 < -45, y + (y0 + 45) * 0.05 * g("lower_face_length"), y)
    jaw = 1 + 0.06 * g("jaw_width") * _smoothstep(-40, -95, y0)
    temple = 1 + 0.04 * g("temple_width") * _smoothstep(0, 40, y0)
    x = a * np.cos(ph) * np.sin(th) * _taper(y0) * jaw * temple
    z = c * np.cos(ph) * np.cos(th) + CENTRE_Z
    # Lower face a little in front of the egg (maxilla, chin), forehead sloping back.
    z += 17.0 * _smoothstep(-25, -85, y0) * np.cos(th) ** 2
    z -= (6.0 + 4.0 * g("forehead_slope")) * _smoothstep(20, 80, y0)
    z += 2.5 * g("face_tilt_depth") * (y0 / 100.0)
    # Features are height fields over the base (x, y), faded where the base turns sideways.
    X, Y = A * np.cos(ph) * np.sin(th) * _taper(y0), y0
    front = np.clip(np.cos(th), 0.0, 1.0) ** 1.5 * _smoothstep(-125, -105, Y)
    h = np.zeros_like(X)
    # Nose: bridge to tip, alae, nostril grooves.
    nl = 1 + 0.04 * g("nose_length")
    nw = 1 + 0.08 * g("nose_width")
    npr = 1 + 0.1 * g("nose_protrusion")
    xn = X - 1.2 * g("nose_deviation") * _smoothstep(0, -40, Y)
    t = np.clip(-Y / (38.0 * nl), 0.0, 1.0)
    ridge_w = (5.0 + 7.0 * t) * nw
    ridge_h = npr * ((7.0 + 2.0 * g("nose_bridge")) + 17.0 * t ** 1.4)
    ridge = ridge_h * np.exp(-0.5 * (xn / ridge_w) ** 2) * _smoothstep(6, -4, Y)
    tip_y = -38.0 * nl + 1.5 * g("nose_tip_up")
    ridge *= 1.0 - _smoothstep(tip_y - 1, tip_y - 12, Y)
    h += ridge
    h += 5.0 * npr * _bump(xn, Y, 0, tip_y - 2, 9 * nw, 7)
    for s in (-1, 1):
        h += 9.0 * npr * _bump(xn, Y, s * 13 * nw, -44 * nl, 8 * nw, 7)
        h -= 3.0 * _bump(xn, Y, s * 7 * nw, -49 * nl, 4 * nw, 2.5)
    h += 2.0 * _bump(X, Y, 0, -56, 10, 7)  # philtrum/maxilla
    h -= 1.2 * _bump(X, Y, 0, -57, 2.5, 6)  # philtrum groove
    # Eyes: socket, eyeball and lids, brow ridge.
    es = 1 + 0.05 * g("eye_spacing")
    ez = 1 + 0.08 * g("eye_size")
    for s in (-1, 1):
        ex = s * 31.0 * es
        h -= (9.0 + 1.5 * g("eye_depth")) * _bump(X, Y, ex, 0.5, 22 * ez, 14 * ez, 1.5)
        h += 6.0 * _bump(X, Y, ex, 0.0, 14 * ez, 5.5 * ez, 1.0)  # eyeball and lids
        h += 1.2 * _bump(X, Y, ex, 5.5 * ez, 13 * ez, 2.0)  # upper lid fold
        h += (4.0 + 1.2 * g("brow_ridge")) * _bump(X, Y, s * 30, 14 + 1.5 * g("brow_height"),
                                                   26, 7)
        h += (4.0 + 1.5 * g("cheekbones")) * _gauss(X, Y, s * 44, -24, 16, 12)
        h += 2.0 * g("cheek_fullness") * _gauss(X, Y, s * 40, -55, 16, 16)
    # Lips and chin.
    mw = 1 + 0.06 * g("mouth_width")
    my = MOUTH_Y + 2.0 * g("mouth_height")
    h += (7.0 + 1.0 * g("upper_lip")) * _bump(X, Y, 0, my + 5.0, 26 * mw, 8.0, 1.2)
    h += (6.0 + 1.0 * g("lower_lip")) * _bump(X, Y, 0, my - 6.5, 23 * mw, 7.5, 1.2)
    h -= 2.5 * _bump(X, Y, 0, my - 17, 18, 5)  # mentolabial sulcus
    h += (8.0 + 2.0 * g("chin_forward")) * _bump(X, Y, 0, -98 + 2 * g("chin_height"), 30, 18)
    # Lips part slightly along the slit: the lower copies sit 0.01 mm lower so that both lips
    # keep distinct positions (normals stay well defined) while looking closed.
    y = np.where(lower_lip, y - 0.01, y)
    z = z + h * front
    x = x * (1 + 0.015 * g("asymmetry") * np.sign(x))
    return np.stack([x, y, z], axis=1)


def _random_fields(param: np.ndarray, rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, N) low-frequency fields over the grid: sums of a few broad bumps, unit variance."""
    th, ph = param[:, 0], param[:, 1]
    out = np.zeros((n, len(param)))
    for k in range(n):
        for _ in range(4):
            ct, cp = rng.uniform(-1.3, 1.3), rng.uniform(-1.2, 0.9)
            r = rng.uniform(0.25, 0.6)
            out[k] += rng.standard_normal() * np.exp(-0.5 * ((th - ct) ** 2 + (ph - cp) ** 2)
                                                     / r**2)
        out[k] /= max(out[k].std(), 1e-9)
    return out


# --------------------------------------------------------------------------------------------
# Expressions: displacement fields on the mean face (weight 1 = the full expression)
# --------------------------------------------------------------------------------------------
def _expressions(V: np.ndarray, lower_lip: np.ndarray, L: np.ndarray):
    x, y, z = V[:, 0], V[:, 1], V[:, 2]
    front = np.clip((z - z.min()) / (np.ptp(z) + 1e-9), 0, 1)
    names, fields = [], []

    def add(name, d):
        names.append(name)
        fields.append(d)

    # jawOpen: rotate everything below the mouth (and the lower lip copies) about the jaw hinge.
    hinge = np.array([0.0, -35.0, -75.0])
    below = np.where(lower_lip, 1.0, _smoothstep(-66, -82, y))
    ang = np.radians(14.0)
    rel = V - hinge
    rot = np.stack([rel[:, 0], np.cos(ang) * rel[:, 1] - np.sin(ang) * rel[:, 2],
                    np.sin(ang) * rel[:, 1] + np.cos(ang) * rel[:, 2]], 1) + hinge
    add("jawOpen", (rot - V) * below[:, None])
    for s, suffix in ((-1, "R"), (1, "L")):  # _R is the subject's right = viewer's left (x < 0)
        corner = L[54] if s > 0 else L[48]
        w = _gauss(x, y, corner[0], corner[1], 13, 11) * front
        add(f"mouthSmile_{suffix}", w[:, None] * np.array([s * 4.0, 5.0, -2.5]))
        add(f"mouthFrown_{suffix}", w[:, None] * np.array([s * 1.0, -4.5, -0.5]))
        eye = L[42:48].mean(0) if s > 0 else L[36:42].mean(0)
        upper = _bump(x, y, eye[0], eye[1] + 1.0, 15, 7.0) * (y > eye[1] - 4.5)
        add(f"eyeBlink_{suffix}", upper[:, None] * np.array([0.0, -1.0, 0.3])
            * np.clip(y - (eye[1] - 4.5), 0, None)[:, None])
        brow = L[22:27].mean(0) if s > 0 else L[17:22].mean(0)
        bw = _gauss(x, y, brow[0], brow[1], 20, 10) * front
        add(f"browDown_{suffix}", bw[:, None] * np.array([-s * 1.5, -5.0, -1.0]))
        outer = _gauss(x, y, brow[0] + s * 8, brow[1], 10, 9) * front
        add(f"browOuterUp_{suffix}", outer[:, None] * np.array([0.0, 5.0, 0.0]))
        cheek = _gauss(x, y, s * 42, -50, 14, 14) * front
        add(f"cheekPuff_{suffix}", cheek[:, None] * np.array([s * 5.0, 0.0, 4.0]))
    inner = _gauss(x, y, 0, 15, 14, 9) * front
    add("browInnerUp", inner[:, None] * np.array([0.0, 6.0, 0.5]))
    lips = np.maximum(_bump(x, y, 0, MOUTH_Y, 30, 16, 1.0), lower_lip * 1.0) * front
    add("mouthPucker", np.stack([-0.3 * x * lips, np.zeros_like(x), 7.0 * lips], 1))
    corners = sum(_gauss(x, y, L[i][0], L[i][1], 10, 10) * np.sign(L[i][0]) for i in (48, 54))
    add("mouthStretch", np.stack([6.0 * corners, -2.0 * np.abs(corners), -1.5 * np.abs(corners)],
                                 1) * front[:, None])
    nose_sides = sum(_gauss(x, y, s * 13, -40, 7, 9) for s in (-1, 1)) * front
    add("noseSneer", nose_sides[:, None] * np.array([0.0, 3.0, 1.0]))
    return names, np.stack(fields).astype(np.float64)


# --------------------------------------------------------------------------------------------
# Landmarks
# --------------------------------------------------------------------------------------------
def _landmarks(V: np.ndarray, normals: np.ndarray, lower_lip: np.ndarray, slit: np.ndarray):
    """68 iBUG vertex indices: interior points by layout, jaw points on the frontal silhouette."""
    lm = np.zeros(68, dtype=np.int64)
    front = (normals[:, 2] > 0.35) & (V[:, 2] > -40)
    for k, (cx, cy) in enumerate(CANONICAL_INTERIOR, start=17):
        if 60 <= k <= 67:  # inner lip: the slit vertices, upper (60..64) or lower (65..67) copy
            cand = slit & (lower_lip if k >= 65 else ~lower_lip)
            if k in (60, 64):
                cand = slit & ~lower_lip
        else:
            cand = front & ~slit
        ids = np.flatnonzero(cand)
        lm[k] = ids[np.argmin((V[ids, 0] - cx) ** 2 + (V[ids, 1] - cy) ** 2)]
    # Jaw 0..16: silhouette points (normal nearly perpendicular to the view) seen from the nose,
    # at angles from the subject's right ear (viewer's left) under the chin to the left ear.
    centre = np.array([0.0, -12.0])
    sil = np.flatnonzero((np.abs(normals[:, 2]) < 0.25) & (V[:, 1] < -5) & (V[:, 2] > -95))
    rel = V[sil, :2] - centre
    ang = np.arctan2(rel[:, 1], rel[:, 0])
    targets = np.radians(np.linspace(-178.0, -2.0, 17))  # 0: image left, 8: chin, 16: right
    for k, t in enumerate(targets):
        d = np.abs(np.angle(np.exp(1j * (ang - t))))
        # The lower jaw's contour is where the face turns under the chin, not the underside
        # further back: keep those points in front.
        near = (d < np.radians(4.0)) & ((V[sil, 2] > -45) | (k < 4) | (k > 12))
        pick = sil[near] if near.any() else sil[[np.argmin(d)]]
        # Outermost silhouette point along that direction.
        lm[k] = pick[np.argmax(np.linalg.norm(V[pick, :2] - centre, axis=1))]
    return lm


# --------------------------------------------------------------------------------------------
# Assembly and cache
# --------------------------------------------------------------------------------------------
def generate(seed: int = 0) -> FaceModel:
    """Build the model from scratch (a few seconds). Prefer `builtin_model()`, which caches."""
    rng = np.random.default_rng(seed)
    param, F, lower_lip, slit = _topology()
    mean = _surface(param, lower_lip, {})
    F = geometry.orient_outward(mean, F)
    normals = geometry.vertex_normals(mean, F)

    # Identity: PCA of random anthropometric faces plus smooth random fields along the normal.
    fields = _random_fields(param, rng, 16)
    # Random fields move vertices along the smooth egg direction, not the feature normals:
    # displacing along normals that turn quickly (eye sockets, nostrils) would fold the mesh.
    th, ph = param[:, 0], param[:, 1]
    radial = np.stack([np.cos(ph) * np.sin(th), np.sin(ph), np.cos(ph) * np.cos(th)], 1)
    samples = np.empty((N_ID_SAMPLES, mean.size))
    for i in range(N_ID_SAMPLES):
        p = dict(zip(ANTHROPOMETRY, rng.standard_normal(len(ANTHROPOMETRY)), strict=True))
        V = _surface(param, lower_lip, p)
        V += (1.2 * rng.standard_normal(len(fields)) @ fields)[:, None] * radial
        samples[i] = (V - mean).ravel()
    offset, id_basis, sigma = sigma_scaled_pca(samples, N_ID)
    id_basis = id_basis.reshape(len(sigma), -1, 3)
    mean = mean + offset.reshape(-1, 3)  # the sample mean is the model mean
    normals = geometry.vertex_normals(mean, F)

    lm = _landmarks(mean, normals, lower_lip, slit)
    exp_names, exp_basis = _expressions(mean, lower_lip, mean[lm])
    exp_sigma = np.linalg.norm(exp_basis.reshape(len(exp_basis), -1), axis=1)

    from .albedo import build_albedo_model

    alb_mean, alb_basis, alb_sigma, skin = build_albedo_model(mean, normals, lm, n_modes=N_ALB,
                                                              seed=seed + 1)
    regions = skin_and_face_regions(mean, normals, lm, skin)
    regions["lower_lip_copy"] = lower_lip
    return FaceModel(
        name="mi_face builtin", mean_shape=mean, id_basis=id_basis, exp_basis=exp_basis,
        albedo_mean=alb_mean, albedo_basis=alb_basis, triangles=F, landmarks=lm,
        id_sigma=sigma, exp_sigma=exp_sigma, albedo_sigma=alb_sigma, exp_names=exp_names,
        expression_kind="blendshape",
        contour_candidates=contour_candidates(mean, normals, lm, regions["face"]),
        regions=regions, source=f"procedural (mi_face.model.builtin v{VERSION}, seed {seed})",
        source_units="mm", license="MIT (generated by mi_face)",
        albedo_source="mi_face spectral skin model (mi_face.model.albedo)")


def builtin_model(seed: int = 0) -> FaceModel:
    """The built-in model, generated once and cached as an mi_face `.npz` (`model.cache`)."""
    from .cache import cached_model

    return cached_model("builtin", [str(VERSION), str(seed)], lambda: generate(seed))
