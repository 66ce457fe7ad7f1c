"""Albedo detail outside a face model's albedo space: benchmark faces that do not flatter.

A model's albedo space (mi_face's own: 20 modes of smooth, regional skin colour) cannot show
what real faces do: blotches and freckles of melanin, patches of redness, stubble, brows of any
hair colour, irises of any colour, pores. A fit meets all of it in a photograph; faces
coloured inside the model's own space never test it. `detailed_albedo` multiplies a model
albedo by such detail, drawn at random per face on the mesh in millimetres, so that it looks
alike on any topology. The colour directions are those of the chromophores in log-reflectance
(melanin absorbs more towards blue, haemoglobin most in green), the amplitudes those of
ordinary skin; the detail is mostly above the spatial frequencies of the model's modes, and its
colour varies from face to face in ways the modes' sample of 200 faces does not span.
"""

from __future__ import annotations

import numpy as np

from ..model.albedo import HAEMOGLOBIN_DIRECTION, MELANIN_DIRECTION, face_regions, polygon_weight

# Hair colours between which brows and stubble are drawn (linear sRGB).
DARK_HAIR = np.array([0.025, 0.018, 0.012])
FAIR_HAIR = np.array([0.30, 0.21, 0.12])
IRIS_COLOURS = np.array([[0.05, 0.028, 0.015],  # brown
                         [0.10, 0.13, 0.17],    # blue-grey
                         [0.08, 0.10, 0.05]])   # green-hazel


def smooth_field(P: np.ndarray, rng: np.random.Generator, n_blobs: int,
                 radius_mm: tuple[float, float], where: np.ndarray) -> np.ndarray:
    """(N,) zero-mean, unit-std random field on points P (N, 3): a sum of `n_blobs` Gaussians
    of random sign and radius, centred on random points of `where` (bool (N,))."""
    centres = P[rng.choice(np.flatnonzero(where), n_blobs)]
    radii = rng.uniform(*radius_mm, n_blobs)
    signs = rng.choice([-1.0, 1.0], n_blobs) * rng.uniform(0.5, 1.0, n_blobs)
    f = np.zeros(len(P))
    for c, r, s in zip(centres, radii, signs, strict=True):
        f += s * np.exp(-0.5 * ((P - c) ** 2).sum(-1) / r**2)
    f -= f[where].mean()
    return f / max(f[where].std(), 1e-12)


def beard_region(V: np.ndarray, landmarks: np.ndarray, front: np.ndarray) -> np.ndarray:
    """(N,) soft weight of the beard area: inside the jaw line (landmarks 2..14) below the
    nose, the lips left out, on the front of the face (V in the model frame, mm)."""
    L = V[landmarks]
    iod = np.linalg.norm(L[36:42].mean(0) - L[42:48].mean(0))
    jaw = L[2:15, :2]
    top = L[33, 1] - 0.05 * iod
    outline = np.concatenate([jaw, [[jaw[-1, 0], top], [jaw[0, 0], top]]])
    beard = polygon_weight(V[:, :2], outline, 0.15 * iod)
    lips = polygon_weight(V[:, :2], L[48:60, :2], 0.05 * iod)
    return beard * (1.0 - lips) * front


DETAIL_KINDS = ("blotches", "redness", "freckles", "pores", "brows", "stubble", "lips", "iris")


def detailed_albedo(model, V: np.ndarray, albedo: np.ndarray, rng: np.random.Generator,
                    kinds=DETAIL_KINDS) -> np.ndarray:
    """(N, 3) `albedo` (N, 3, linear) of a face with shape V (N, 3, model frame, mm) times
    random detail outside the model's albedo space, clipped to [0, 1].

    Per face: melanin blotches (5-15 mm, +-15 % in log) and redness (8-25 mm), freckles on a
    third of the faces, per-vertex pore-scale noise (4 %), brows of a random hair colour,
    stubble on a third of the faces, lip colour shifted, a random iris colour. `kinds` picks
    which of them are applied (`DETAIL_KINDS`); every kind's randomness is drawn either way,
    so that the same generator gives the same face with any choice of them."""
    unknown = set(kinds) - set(DETAIL_KINDS)
    if unknown:
        from ..errors import ConfigError

        raise ConfigError(f"unknown albedo detail {', '.join(sorted(unknown))}; choose from "
                          f"{', '.join(DETAIL_KINDS)}")
    L = model.landmarks
    if np.any(L < 0):  # the regions need every landmark: only the colour noise then
        L = None
    N = len(V)
    normals = model.vertex_normals(V)
    face = model.face_mask & (normals[:, 2] > -0.2)
    if not face.any():
        face = np.ones(N, bool)
    log_a = np.log(np.clip(albedo, 1e-4, 1.0))
    detail = {  # log-albedo changes (N, 3)
        "blotches": -0.15 * smooth_field(V, rng, 60, (5.0, 15.0), face)[:, None]
        * MELANIN_DIRECTION,
        "redness": -0.10 * smooth_field(V, rng, 30, (8.0, 25.0), face)[:, None]
        * HAEMOGLOBIN_DIRECTION}
    spots = np.zeros(N)
    if rng.uniform() < 1 / 3:  # freckles: small dark spots over the face
        ids = rng.choice(np.flatnonzero(face), int(rng.integers(60, 250)))
        for c, r, d in zip(V[ids], rng.uniform(1.2, 2.5, len(ids)),
                           rng.uniform(0.25, 0.5, len(ids)), strict=True):
            spots = np.maximum(spots, d * np.exp(-0.5 * ((V - c) ** 2).sum(-1) / r**2))
    detail["freckles"] = -spots[:, None] * MELANIN_DIRECTION
    detail["pores"] = rng.normal(0.0, 0.04, (N, 1)) * np.ones(3)  # and fine texture
    for k in ("blotches", "redness", "freckles", "pores"):
        if k in kinds:
            log_a += detail[k]
    a = np.exp(log_a)
    if L is not None:
        regions = face_regions(V, normals, L)
        front = (normals[:, 2] > -0.2).astype(np.float64)
        t = rng.uniform() ** 2
        hair = np.exp((1 - t) * np.log(DARK_HAIR) + t * np.log(FAIR_HAIR))
        k = np.clip(regions.brows * rng.uniform(0.6, 0.95), 0, 1)[:, None]
        texture = np.exp(rng.normal(0, 0.15, (N, 1)))
        if "brows" in kinds:
            a = (1 - k) * a + k * hair * texture
        has_stubble, strength = rng.uniform() < 1 / 3, rng.uniform(0.3, 0.8)
        dots = rng.uniform(0.5, 1.5, N)
        if "stubble" in kinds and has_stubble:  # hair over part of the beard area, in dots
            k = np.clip(beard_region(V, L, front) * strength * dots, 0, 1)[:, None]
            a = (1 - k) * a + k * hair
        redder = rng.normal(0.0, 0.2)
        if "lips" in kinds:
            a *= np.exp(-regions.lips[:, None] * redder * HAEMOGLOBIN_DIRECTION)
        iris = IRIS_COLOURS[rng.integers(len(IRIS_COLOURS))]
        if "iris" in kinds:
            k = regions.iris[:, None]
            a = (1 - k) * a + k * iris
    return np.clip(a, 0.0, 1.0)
