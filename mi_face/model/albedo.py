"""A free, built-in albedo (diffuse reflectance) model that attaches to any face geometry.

ICT-FaceKit, FLAME and the Surrey model have no reflectance model, and the BFM albedo cannot be
redistributed. This module builds one from physics plus face anatomy:

1. **Skin colour from a two-layer spectral skin model.** The epidermis holds melanin, the dermis
   blood. Absorption: eumelanin mu_a = 6.6e11 * lambda^-3.33 cm^-1 (lambda in nm; Jacques 1996,
   "Skin optics", OMLC), oxy/deoxy-haemoglobin from molar extinction data
   (`data/skin_chromophores.json`, Prahl's compilation, 150 g/l haemoglobin in whole blood), and
   the bloodless-tissue baseline 0.244 + 85.3 exp(-(lambda - 154) / 66.2) cm^-1 (Jacques).
   Reduced scattering of skin mu_s' = 46 (lambda / 500 nm)^-1.421 cm^-1 (Jacques 2013, "Optical
   properties of biological tissues: a review"). Each layer is a Kubelka-Munk medium
   (K = 2 mu_a, S = mu_s'): a 60 um epidermis over a semi-infinite dermis, combined with the
   usual two-flux layer formula. Reflectance spectra 380-780 nm become linear sRGB (D65) with
   colour-science and the CIE 1931 observer, normalised so a perfect white diffuser is 1.
   The parameters vary the melanin volume fraction (0.5 %-40 %: very light to very dark skin),
   the blood volume fraction (0.5 %-7 %) and oxygen saturation (60 %-95 %).
2. **Regional variation on soft masks anchored to the model's iBUG landmarks:** lips (more
   blood, less melanin), cheeks (blush: more blood), under-eye (darker, more deoxygenated blood),
   brows (hair: high melanin), and non-skin eye regions (sclera/iris, fixed colours, masked out
   of the "skin" region).
3. **A sigma-scaled linear model:** random faces drawn from distributions of these parameters
   are converted to per-vertex linear RGB and reduced by PCA; basis vectors are scaled by the
   standard deviation of their mode, like the thesis's models.

Assumptions: diffuse only (no specular/subsurface blur), uniform layer thickness, no
carotene/bilirubin, spatially smooth chromophore maps; good for colour statistics and rendering
tests, not for dermatology.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

from .pca import sigma_scaled_pca

WAVELENGTHS = np.arange(380.0, 781.0, 5.0)
EPIDERMIS_CM = 0.006
HB_G_PER_L = 150.0
HB_G_PER_MOL = 64500.0


@lru_cache(maxsize=1)
def _haemoglobin() -> tuple[np.ndarray, np.ndarray]:
    """Absorption coefficients (cm^-1) of whole blood, fully oxygenated and deoxygenated."""
    table = json.loads(resources.files("mi_face.model").joinpath(
        "data/skin_chromophores.json").read_text())
    lam = np.asarray(table["wavelength_nm"], dtype=np.float64)
    out = []
    for key in ("hbo2", "hb"):
        eps = np.exp(np.interp(WAVELENGTHS, lam, np.log(np.asarray(table[key], np.float64))))
        out.append(np.log(10.0) * eps * HB_G_PER_L / HB_G_PER_MOL)
    return out[0], out[1]


def _kubelka_munk_layer(K: np.ndarray, S: np.ndarray, d: float):
    """Reflectance and transmittance of a Kubelka-Munk layer of thickness d (cm)."""
    a = (S + K) / S
    b = np.sqrt(a * a - 1.0)
    sh, ch = np.sinh(b * S * d), np.cosh(b * S * d)
    denom = a * sh + b * ch
    return sh / denom, b / denom


def skin_reflectance(melanin, blood, saturation=0.75) -> np.ndarray:
    """Diffuse reflectance spectra (..., len(WAVELENGTHS)) of skin for volume fractions."""
    melanin = np.asarray(melanin, dtype=np.float64)[..., None]
    blood = np.asarray(blood, dtype=np.float64)[..., None]
    saturation = np.asarray(saturation, dtype=np.float64)[..., None]
    lam = WAVELENGTHS
    baseline = 0.244 + 85.3 * np.exp(-(lam - 154.0) / 66.2)
    mu_melanin = 6.6e11 * lam**-3.33
    oxy, deoxy = _haemoglobin()
    mu_blood = saturation * oxy + (1.0 - saturation) * deoxy
    mu_s = 46.0 * (lam / 500.0) ** -1.421
    K_epi = 2.0 * (melanin * mu_melanin + (1.0 - melanin) * baseline)
    K_derm = 2.0 * (blood * mu_blood + (1.0 - blood) * baseline)
    R_epi, T_epi = _kubelka_munk_layer(K_epi, mu_s, EPIDERMIS_CM)
    q = K_derm / mu_s
    R_derm = 1.0 + q - np.sqrt(q * q + 2.0 * q)  # semi-infinite KM medium
    return R_epi + T_epi**2 * R_derm / (1.0 - R_epi * R_derm)


@lru_cache(maxsize=1)
def _spectrum_to_rgb_matrix() -> np.ndarray:
    """(len(WAVELENGTHS), 3) weights: reflectance spectrum -> linear sRGB under D65."""
    import colour

    shape = colour.SpectralShape(WAVELENGTHS[0], WAVELENGTHS[-1], WAVELENGTHS[1] - WAVELENGTHS[0])
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(shape)
    d65 = colour.SDS_ILLUMINANTS["D65"].copy().align(shape)
    w = cmfs.values * d65.values[:, None]
    w /= w[:, 1].sum()  # Y of the perfect diffuser = 1
    xyz_to_rgb = colour.RGB_COLOURSPACES["sRGB"].matrix_XYZ_to_RGB
    return w @ xyz_to_rgb.T


def spectrum_to_linear_srgb(spectra: np.ndarray) -> np.ndarray:
    return np.asarray(spectra) @ _spectrum_to_rgb_matrix()


def skin_rgb(melanin, blood, saturation=0.75) -> np.ndarray:
    """Linear sRGB albedo of skin with the given chromophore fractions."""
    return np.clip(spectrum_to_linear_srgb(skin_reflectance(melanin, blood, saturation)), 0, 1)


# Log-attenuation directions of the chromophores in linear sRGB (per unit of change, normalised
# to max 1): melanin absorbs more towards blue, haemoglobin most in green.
MELANIN_DIRECTION = np.array([0.55, 0.8, 1.0])
HAEMOGLOBIN_DIRECTION = np.array([0.15, 1.0, 0.7])

# Linear-RGB colours of the non-skin eye regions (sclera slightly off-white, iris mid brown).
SCLERA_RGB = np.array([0.62, 0.58, 0.55])
IRIS_RGB = np.array([0.08, 0.045, 0.025])


@dataclass(frozen=True)
class FaceRegions:
    """Soft (N,) weights in [0, 1] for the regions the albedo model varies."""

    lips: np.ndarray
    cheeks: np.ndarray
    under_eye: np.ndarray
    brows: np.ndarray
    eyes: np.ndarray  # eye openings (sclera + iris), from the eye landmark polygons
    iris: np.ndarray


def polygon_weight(P2: np.ndarray, poly: np.ndarray, soft_mm: float) -> np.ndarray:
    """1 inside the 2D polygon, falling smoothly to 0 over `soft_mm` outside it."""
    from matplotlib.path import Path as MplPath

    inside = MplPath(poly).contains_points(P2)
    seg_a, seg_b = poly, np.roll(poly, -1, axis=0)
    ab = seg_b - seg_a
    t = np.clip(np.einsum("nkd,kd->nk", P2[:, None] - seg_a[None], ab)
                / np.maximum((ab**2).sum(-1), 1e-12), 0, 1)
    closest = seg_a[None] + t[..., None] * ab[None]
    dist = np.linalg.norm(P2[:, None] - closest, axis=-1).min(axis=1)
    outside = np.clip(1.0 - dist / soft_mm, 0.0, 1.0) ** 2 * (3 - 2 * np.clip(
        1.0 - dist / soft_mm, 0.0, 1.0))
    return np.where(inside, 1.0, outside)


def face_regions(V: np.ndarray, normals: np.ndarray, landmarks: np.ndarray) -> FaceRegions:
    """Soft region weights from the iBUG landmarks of a mesh in the model frame (mm).

    The regions are drawn in the frontal (x, y) plane; only vertices whose normal faces the
    viewer and that lie near the landmarks' depth get weight, so the back of a head or the
    inside of the mouth stays untouched.
    """
    L = V[landmarks]
    P2 = V[:, :2]
    face_depth = L[:, 2].min() - 25.0
    front = ((normals[:, 2] > -0.2) & (V[:, 2] > face_depth)).astype(np.float64)
    iod = np.linalg.norm(L[36:42].mean(0) - L[42:48].mean(0))  # inter-ocular distance
    s = iod / 60.0  # regions scale with the face (60 mm: a typical inter-ocular distance)

    lips = polygon_weight(P2, L[48:60, :2], 2.0 * s)
    eyes = np.maximum(polygon_weight(P2, L[36:42, :2], 0.8 * s),
                      polygon_weight(P2, L[42:48, :2], 0.8 * s))
    iris = np.zeros(len(V))
    for eye in (L[36:42], L[42:48]):
        c = eye[:, :2].mean(0)
        r = 0.18 * np.linalg.norm(eye[0, :2] - eye[3, :2])
        iris = np.maximum(iris, np.clip(1.5 - np.linalg.norm(P2 - c, axis=1) / r, 0, 1))
    iris *= eyes

    def blob(center, radius):
        return np.exp(-0.5 * (np.linalg.norm(P2 - center[:2], axis=1) / radius) ** 2)

    cheeks = np.maximum(blob(0.5 * (L[2] + L[31]) + np.array([0, 8 * s, 0]), 14 * s),
                        blob(0.5 * (L[14] + L[35]) + np.array([0, 8 * s, 0]), 14 * s))
    under_eye = np.maximum(blob(L[36:42].mean(0) - np.array([0, 9 * s, 0]), 6 * s),
                           blob(L[42:48].mean(0) - np.array([0, 9 * s, 0]), 6 * s))
    under_eye *= 1.0 - eyes
    brows = np.zeros(len(V))
    for brow in (L[17:22], L[22:27]):
        band = np.concatenate([brow[:, :2] + [0, 2.5 * s], brow[::-1, :2] - [0, 2.5 * s]])
        brows = np.maximum(brows, polygon_weight(P2, band, 1.5 * s))
    # Weights below 1 % are dropped: invisible in colour, and they keep the regions compact.
    return FaceRegions(*(np.where(w * front > 1e-2, w * front, 0.0)
                         for w in (lips, cheeks, under_eye, brows, eyes, iris)))


@dataclass(frozen=True)
class SkinParameters:
    """Means and standard deviations of the chromophore parameters of the random faces."""

    log_melanin: tuple[float, float] = (np.log(0.06), 0.85)  # 0.5 %..40 % at +-3 sigma
    log_blood: tuple[float, float] = (np.log(0.02), 0.35)
    saturation: tuple[float, float] = (0.78, 0.06)
    lips_blood: tuple[float, float] = (0.09, 0.02)  # added dermal blood fraction in the lips
    lips_melanin_factor: tuple[float, float] = (0.45, 0.1)
    cheeks_blood: tuple[float, float] = (0.012, 0.006)
    under_eye_melanin_factor: tuple[float, float] = (1.25, 0.12)
    under_eye_saturation: tuple[float, float] = (-0.15, 0.05)
    brows_darkness: tuple[float, float] = (0.7, 0.12)  # blend towards hair colour


def _trilinear(table: np.ndarray, axes, pts: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of `table` (n0, n1, n2, C) on uniform `axes` at pts (..., 3)."""
    idx, frac = [], []
    for d, ax in enumerate(axes):
        t = (pts[..., d] - ax[0]) / (ax[1] - ax[0])
        i = np.clip(np.floor(t).astype(np.int64), 0, len(ax) - 2)
        idx.append(i)
        frac.append(np.clip(t - i, 0.0, 1.0)[..., None])
    (i, j, k), (a, b, c) = idx, frac
    out = 0.0
    for di, wi in ((0, 1 - a), (1, a)):
        for dj, wj in ((0, 1 - b), (1, b)):
            for dk, wk in ((0, 1 - c), (1, c)):
                out = out + wi * wj * wk * table[i + di, j + dj, k + dk]
    return out


def _sample_albedos(regions: FaceRegions, n_samples: int, rng: np.random.Generator,
                    params: SkinParameters) -> np.ndarray:
    """(n_samples, N, 3) per-vertex linear-RGB albedos of random faces."""
    # Skin colour is a smooth function of (log melanin, log blood, saturation): tabulate it
    # once and interpolate, instead of evaluating spectra per vertex and sample.
    axes = (np.linspace(np.log(0.002), np.log(0.6), 40), np.linspace(np.log(0.002),
                                                                      np.log(0.2), 30),
            np.linspace(0.3, 1.0, 8))
    M, B, S = np.meshgrid(*axes, indexing="ij")
    table = skin_rgb(np.exp(M), np.exp(B), S).astype(np.float32)

    def lookup(pts):
        return _trilinear(table, axes, pts)

    def draw(p):
        return rng.normal(p[0], p[1], size=(n_samples, 1))

    # Per-sample global parameters and regional offsets.
    mel_g, blood_g, sat_g = np.exp(draw(params.log_melanin)), np.exp(draw(params.log_blood)), \
        draw(params.saturation)
    lips_mel, eye_mel = draw(params.lips_melanin_factor), draw(params.under_eye_melanin_factor)
    lips_blood, cheeks_blood = draw(params.lips_blood), draw(params.cheeks_blood)
    eye_sat, brow_k = draw(params.under_eye_saturation), draw(params.brows_darkness)

    def point(mel, blood, sat):
        return np.stack([np.log(np.clip(mel, 0.002, 0.6)), np.log(np.clip(blood, 0.002, 0.2)),
                         np.clip(sat, 0.3, 1.0)], axis=-1)

    # Vertices outside every region share one colour per sample: look that up once, and only
    # the vertices a region touches individually.
    N = len(regions.lips)
    rgb = np.repeat(lookup(point(mel_g, blood_g, sat_g)), N, axis=1).reshape(n_samples, N, 3)
    t = np.flatnonzero((regions.lips + regions.cheeks + regions.under_eye + regions.brows) > 0)
    lips, cheeks, under, brows = (w[t][None] for w in (regions.lips, regions.cheeks,
                                                       regions.under_eye, regions.brows))
    mel = mel_g * (1.0 + lips * (lips_mel - 1.0) + under * (eye_mel - 1.0))
    blood = blood_g + lips * lips_blood + cheeks * cheeks_blood
    sat = sat_g + under * eye_sat
    skin = lookup(point(mel, blood, sat).reshape(-1, 3)).reshape(n_samples, len(t), 3)
    # Brows blend towards a hair colour: the same blood, four times the melanin, half as bright.
    b = np.flatnonzero(brows[0] > 0)
    hair = 0.5 * lookup(point(4.0 * mel[:, b], blood[:, b], sat[:, b]).reshape(-1, 3))
    k = np.clip(brows[:, b] * brow_k, 0.0, 1.0)[..., None]
    skin[:, b] = (1 - k) * skin[:, b] + k * hair.reshape(n_samples, len(b), 3)
    rgb[:, t] = skin
    eye_colour = (1 - regions.iris)[:, None] * SCLERA_RGB + regions.iris[:, None] * IRIS_RGB
    e = regions.eyes[None, :, None]
    return np.clip((1 - e) * rgb + e * eye_colour[None], 0.0, 1.0)


def build_albedo_model(V: np.ndarray, normals: np.ndarray, landmarks: np.ndarray,
                       n_modes: int = 20, n_samples: int = 200, seed: int = 0,
                       params: SkinParameters | None = None):
    """(mean (N, 3), sigma-scaled basis (K, N, 3), sigma (K,), skin mask (N,)) for a mesh.

    `landmarks` with -1 entries (undefined) fall back to a uniform skin model without regions.
    """
    params = params or SkinParameters()
    rng = np.random.default_rng(seed)
    N = len(V)
    if np.all(landmarks >= 0):
        regions = face_regions(V, normals, landmarks)
    else:
        zero = np.zeros(N)
        regions = FaceRegions(zero, zero, zero, zero, zero, zero)
    X = _sample_albedos(regions, n_samples, rng, params).reshape(n_samples, -1)
    mean, basis, sigma = sigma_scaled_pca(X, n_modes)
    mean, basis = mean.reshape(N, 3), basis.reshape(-1, N, 3)
    skin = (regions.eyes < 0.05) & (regions.brows < 0.2) & (regions.lips < 0.2)
    return mean, basis, sigma, skin


# Skin colour that a face's few albedo modes leave unexplained (blotches, redness, freckles:
# an assumption of the order of the detail in `data/skin_detail.py`, not a fitted value):
# RMS in log-reflectance over the face area, per chromophore.
DETAIL_LOG_RMS = 0.1


def manifold_harmonics(model, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(vertex ids (F,), fields (F, n)): the n smoothest non-constant eigenfunctions of the
    Laplace-Beltrami operator (cotangent Laplacian, lumped areas; Vallet and Levy 2008) on the
    largest connected piece of the model's face area, mean shape, unit RMS each. Cached
    (`model.cache`): about a second on ICT-FaceKit."""
    from .cache import cached_arrays

    key = b"".join(np.ascontiguousarray(a).tobytes() for a in (
        model.mean_shape, model.triangles, model.face_mask, np.array([n])))
    out = cached_arrays("harmonics", key, lambda: _manifold_harmonics(model, n))
    return out["vertices"], out["fields"]


def _manifold_harmonics(model, K: int) -> dict:
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla
    from scipy.sparse.csgraph import connected_components

    from ..geometry import adjacency, cotangent_laplacian

    N = model.n_vertices
    # The face area's largest connected piece of mesh (islands such as eyes stay unchanged:
    # each would add a constant mode of its own).
    inside = np.zeros(N, bool)
    inside[model.face_vertices] = True
    tri = model.triangles[inside[model.triangles].all(axis=1)]
    _, label = connected_components(adjacency(tri, N), directed=False)
    used = np.unique(tri)
    face = used[label[used] == np.bincount(label[used]).argmax()]
    tri = tri[np.isin(tri, face).all(axis=1)]
    index = np.full(N, -1)
    index[face] = np.arange(len(face))
    # Manifold harmonics: L phi = lambda M phi with the cotangent Laplacian and lumped vertex
    # areas of the mean face, so that the modes are smooth in millimetres on any mesh.
    Vf, Ff = model.mean_shape[face].astype(np.float64), index[tri]
    L = cotangent_laplacian(Vf, Ff)
    area = 0.5 * np.linalg.norm(np.cross(Vf[Ff[:, 1]] - Vf[Ff[:, 0]], Vf[Ff[:, 2]] - Vf[Ff[:, 0]]),
                                axis=1)
    M = sp.diags(np.bincount(Ff.ravel(), np.repeat(area / 3, 3), len(face)))
    # A fixed start vector and sign make the modes the same on every machine and run.
    v0 = np.random.default_rng(0).uniform(0.5, 1.5, len(face))
    _, phi = sla.eigsh(L.tocsc(), k=K + 1, M=M.tocsc(), sigma=-1e-3, which="LM", v0=v0)
    phi = phi[:, 1:]  # the constant (a global colour change) is the albedo modes' job
    phi *= np.sign(phi[np.abs(phi).argmax(axis=0), np.arange(K)])
    phi /= np.sqrt((phi**2).mean(0))  # unit RMS over the face area
    return {"vertices": face, "fields": phi}


def detail_basis(model, n_harmonics: int, log_rms: float = DETAIL_LOG_RMS):
    """(sigma-scaled basis (2K, N, 3), sigma (2K,)) of smooth skin-colour detail on the face
    area: the K `manifold_harmonics` as changes of melanin and of blood (their log-reflectance
    directions, `MELANIN_DIRECTION`, `HAEMOGLOBIN_DIRECTION`), each relative to the mean albedo.

    Appended to a model's albedo basis for Opt (`OptSettings.albedo_detail`), it lets the fit
    explain smooth colour variation the albedo modes cannot (blotches, redness), which would
    otherwise be explained by the shape (docs/notes/fitting-log.md). The chromophores'
    directions rather than free RGB: the colour changes skin shows. Melanin's is close to a
    change of brightness, so these modes compete with shading; their prior, `log_rms` spread
    evenly over the modes, sets the balance."""
    N, K = model.n_vertices, int(n_harmonics)
    face, phi = manifold_harmonics(model, K)
    sigma = np.full(2 * K, log_rms / np.sqrt(K))
    basis = np.zeros((2 * K, N, 3))
    for j, direction in enumerate((MELANIN_DIRECTION, HAEMOGLOBIN_DIRECTION)):
        basis[j * K:(j + 1) * K, face] = (sigma[0] * phi.T[..., None] * direction
                                          * model.albedo_mean[face][None])
    return basis, sigma
