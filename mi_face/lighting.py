"""Spherical-harmonics lighting: basis, irradiance, MoFA gamma <-> radiance, envmap <-> SH.

Conventions (docs/conventions.md, checked numerically in the tests):
- Real SH without the Condon-Shortley phase, 3 bands, order i = l*l + l + m:
  [Y00, Y1-1, Y10, Y11, Y2-2, Y2-1, Y20, Y21, Y22]. (`dr.sh_eval` uses the Condon-Shortley
  phase; never mix the two.)
- Radiance L(w) = sum_i L_i Y_i(w), w the direction towards the light, in the *view frame*
  (x right, y up, z towards the camera), which is also the Mitsuba world frame of
  `mi_face.integrators.path` scenes.
- Irradiance E(n) (Ramamoorthi & Hanrahan 2001), a Lambertian surface of albedo rho shows
  rho E(n) / pi.
- MoFA's gamma: shaded radiance c = rho * sum_i gamma_i Y_i(n), hence gamma_i = (A_l / pi) L_i
  with A_0 = pi, A_1 = 2 pi / 3, A_2 = pi / 4: L_0m = gamma_0m, L_1m = 1.5 gamma_1m,
  L_2m = 4 gamma_2m. The code vector stores gamma; this module is the only place converting.

Arrays: coefficients are (3, 9), channel-major, like the code's gamma. The basis functions take
any array type with arithmetic (numpy or Dr.Jit), so the integrators share this one definition.
"""

from __future__ import annotations

import numpy as np

SH_NAMES = ("Y00", "Y1-1", "Y10", "Y11", "Y2-2", "Y2-1", "Y20", "Y21", "Y22")
BAND = np.array([0, 1, 1, 1, 2, 2, 2, 2, 2])
# A_l / pi: the Lambertian cosine lobe's SH convolution weights over pi.
GAMMA_PER_RADIANCE = np.array([1.0, 2.0 / 3.0, 0.25])[BAND]

C1, C2, C3, C4, C5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708


def sh_basis(x, y, z) -> list:
    """The 9 real SH basis functions at unit directions (x, y, z); any array type."""
    return [
        0.282095 + 0.0 * x,
        0.488603 * y,
        0.488603 * z,
        0.488603 * x,
        1.092548 * x * y,
        1.092548 * y * z,
        0.315392 * (3.0 * z * z - 1.0),
        1.092548 * x * z,
        0.546274 * (x * x - y * y),
    ]


def sh_basis_np(dirs: np.ndarray) -> np.ndarray:
    """(..., 9) basis values for unit directions (..., 3)."""
    d = np.asarray(dirs, dtype=np.float64)
    return np.stack(sh_basis(d[..., 0], d[..., 1], d[..., 2]), axis=-1)


def gamma_to_radiance(gamma: np.ndarray) -> np.ndarray:
    """MoFA shading coefficients (..., 3, 9) -> radiance SH coefficients (..., 3, 9)."""
    return np.asarray(gamma, dtype=np.float64) / GAMMA_PER_RADIANCE


def radiance_to_gamma(L: np.ndarray) -> np.ndarray:
    return np.asarray(L, dtype=np.float64) * GAMMA_PER_RADIANCE


def shading(gamma: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """sum_i gamma_i Y_i(n): (N, 3) shading factors; radiance = albedo * shading."""
    return sh_basis_np(normals) @ np.asarray(gamma, dtype=np.float64).T


def irradiance(L: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Ramamoorthi-Hanrahan irradiance E(n) (N, 3) of radiance SH L (3, 9)."""
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[..., 0:1], n[..., 1:2], n[..., 2:3]
    L = np.asarray(L, dtype=np.float64)
    l00, l1m1, l10, l11, l2m2, l2m1, l20, l21, l22 = (L[:, i] for i in range(9))
    return (C4 * l00 - C5 * l20 + C3 * l20 * z * z
            + 2 * C2 * (l11 * x + l1m1 * y + l10 * z)
            + C1 * l22 * (x * x - y * y)
            + 2 * C1 * (l2m2 * x * y + l21 * x * z + l2m1 * y * z))


# ------------------------------------------------------------------------------------------
# Environment maps (equirectangular, Mitsuba's `envmap` convention)
# ------------------------------------------------------------------------------------------
def envmap_directions(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) unit directions of envmap pixels and (H, W) solid angles.

    Pixel (i, j) looks along (sin t sin p, cos t, -sin t cos p), t = pi (i + .5) / H,
    p = 2 pi (j + .5) / W (row 0 at +y, the centre column along +z), as Mitsuba's envmap does
    with an identity `to_world`.
    """
    t = np.pi * (np.arange(height) + 0.5) / height
    p = 2 * np.pi * (np.arange(width) + 0.5) / width
    T, P = np.meshgrid(t, p, indexing="ij")
    d = np.stack([np.sin(T) * np.sin(P), np.cos(T), -np.sin(T) * np.cos(P)], axis=-1)
    dA = (np.pi / height) * (2 * np.pi / width) * np.sin(T)
    return d, dA


def envmap_to_sh(image: np.ndarray, rotation: np.ndarray | None = None) -> np.ndarray:
    """Project an (H, W, 3) radiance map onto radiance SH (3, 9) with solid-angle weights.

    `rotation` (3, 3) maps envmap directions into the view frame (default: identity).
    """
    img = np.asarray(image, dtype=np.float64)
    if img.ndim != 3 or img.shape[2] < 3 or img.shape[0] < 2 or img.shape[1] < 2:
        raise ValueError(f"an environment map must be (H, W, 3), got {img.shape}")
    d, dA = envmap_directions(*img.shape[:2])
    if rotation is not None:
        d = d @ np.asarray(rotation, dtype=np.float64).T
    Y = sh_basis_np(d)  # (H, W, 9)
    return np.einsum("hwc,hwi,hw->ci", img[..., :3], Y, dA)


def sh_to_envmap(L: np.ndarray, height: int = 64, width: int = 128):
    """(H, W, 3) non-negative radiance map of SH radiance L (3, 9), and the clamped share.

    An SH reconstruction can go negative; such texels are set to 0. Returns (image, removed)
    where `removed` (3,) is the fraction of |radiance| energy (solid-angle weighted) the clamp
    took away per channel, so callers can report or reject it.
    """
    d, dA = envmap_directions(height, width)
    img = sh_basis_np(d) @ np.asarray(L, dtype=np.float64).T
    neg = np.clip(-img, 0, None)
    total = np.einsum("hwc,hw->c", np.abs(img), dA)
    removed = np.einsum("hwc,hw->c", neg, dA) / np.maximum(total, 1e-30)
    return np.clip(img, 0, None).astype(np.float32), removed


def rotation_y(angle: float) -> np.ndarray:
    """Rotation about the view frame's up axis (turns an environment around the face)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rotate_sh(L: np.ndarray, R: np.ndarray, n_dirs: int = 64) -> np.ndarray:
    """Radiance SH of the environment rotated by R: L'(w) = L(R^T w), by exact re-projection.

    Bands do not mix under rotation, so a quadrature exact for degree-4 products (a dense
    spherical grid) recovers the rotated coefficients to float precision.
    """
    d, dA = envmap_directions(n_dirs, 2 * n_dirs)
    values = sh_basis_np(d @ np.asarray(R, dtype=np.float64)) @ np.asarray(L).T  # L(R^T w)
    return np.einsum("hwc,hwi,hw->ci", values, sh_basis_np(d), dA)
