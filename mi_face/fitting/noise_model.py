"""Opt's term weights from noise models instead of hand-set ratios (docs/fitting.md).

Opt's energy is read as a negative log-likelihood (times 2):

    E(x) = N_eff / b * mean_i w_i ||r_i||  +  sum_j c_j ||u_j - s_j||^2 / sigma_lm^2
           + ||alpha||^2 + ||beta||^2 + ||delta||^2

- Landmarks: Gaussian detection noise of sigma_lm pixels, the same sigma the landmark stage
  assumes (`FitSettings.sigma_px`), so both stages weigh a landmark alike.
- Prior: the model's coefficients are in units of their standard deviation: unit weights.
- Photometric: the l2,1 norm is the likelihood of residuals with density ~ exp(-||r|| / b) (a
  3-D Laplace law); b is estimated from the residuals at the start of every Gauss-Newton step
  (robustly: the median of ||r|| over 2.674, the median of a Gamma(3, 1) variable). The
  residuals that remain are mostly model error (interreflections, the SH band limit, hair,
  eyes), which is smooth across the face, not independent per vertex: counted as thousands of
  independent observations it would outweigh the landmarks and the prior by far. They count
  as N_eff independent observations, the face's area over the area one correlated patch
  covers: N_eff = A / (2 pi l^2), with l the distance (px) at which the residuals'
  correlation falls to 1/e (an exponential correlation model, whose integral scale is
  2 pi l^2). Where the image is explained down to pixel noise, l is about a pixel and N_eff is
  the number of pixels; where model error dominates, N_eff drops and the landmarks and prior
  keep the shape.
- Robust lane weights w_i (Cauchy): residuals far beyond the estimated scale (an eye, a
  highlight, the background at the silhouette) lose their pull, w = 1 / (1 + (||r|| / (c b))^2)
  with c b at the 99th percentile of the Laplace law's norm (c = 8.4: Gamma(3, 1)'s 99 %
  point).

Every estimate is held constant within a step (as the IRLS weights of eq. 4.11 are), so the
step's energy comparison is exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..losses import LossWeights

GAMMA3_MEDIAN = 2.674  # median of Gamma(3, 1): ||r|| / b for a 3-D Laplace residual
GAMMA3_P99 = 8.406  # its 99th percentile
MAX_PAIRS_LANES = 800  # lanes used for the correlation estimate (pairs: 320k)


@dataclass(frozen=True)
class PhotometricNoise:
    """The photometric noise of one image at one Gauss-Newton step."""

    scale: float  # b (linear RGB units)
    correlation_px: float  # l
    effective_samples: float  # N_eff
    lane_weights: np.ndarray  # (S,) robust weights (0 where a lane is not visible)

    @property
    def image_weight(self) -> float:
        """N_eff / b: the photometric term's weight against the unit prior."""
        return self.effective_samples / self.scale


def noise_weights(weights: LossWeights, width: int, sigma_px: float) -> LossWeights:
    """The noise-model weights: photometric 1 (times each image's N_eff / b), landmarks
    width^2 / sigma^2 (the landmark term is in image-width units), a unit prior."""
    return LossWeights(photo=1.0, land=(width / sigma_px) ** 2, reg=1.0, beta=1.0, delta=1.0,
                       eps=weights.eps)


def correlation_length(residuals: np.ndarray, uv: np.ndarray, max_px: float = 64.0,
                       seed: int = 0) -> float:
    """Distance (px) at which the correlation of the residuals (S, 3) at image positions
    uv (S, 2) falls to 1/e: the correlogram over 1 px bins, interpolated linearly."""
    e = residuals - residuals.mean(0)
    if len(e) > MAX_PAIRS_LANES:
        pick = np.random.default_rng(seed).choice(len(e), MAX_PAIRS_LANES, replace=False)
        e, uv = e[pick], uv[pick]
    var = float((e * e).sum(1).mean())
    if var <= 0 or len(e) < 8:
        return 1.0
    i, j = np.triu_indices(len(e), 1)
    d = np.linalg.norm(uv[i] - uv[j], axis=1)
    prod = (e[i] * e[j]).sum(1)
    edges = np.arange(0.0, max_px + 1.0)
    k = np.digitize(d, edges) - 1
    ok = (k >= 0) & (k < len(edges) - 1)
    num = np.bincount(k[ok], prod[ok], len(edges) - 1)
    cnt = np.bincount(k[ok], minlength=len(edges) - 1)
    centres = edges[:-1] + 0.5
    have = cnt >= 20
    rho = num[have] / cnt[have] / var
    centres = centres[have]
    below = np.flatnonzero(rho < np.exp(-1.0))
    if below.size == 0:
        return float(max_px)
    b = below[0]
    if b == 0:
        return float(max(centres[0], 1.0))
    # linear interpolation between the last bin above 1/e and the first below it
    r0, r1, c0, c1 = rho[b - 1], rho[b], centres[b - 1], centres[b]
    return float(max(c0 + (r0 - np.exp(-1.0)) / (r0 - r1) * (c1 - c0), 1.0))


def hull_area(uv: np.ndarray) -> float:
    """Area (px^2) of the convex hull of the points uv (M, 2)."""
    from scipy.spatial import ConvexHull, QhullError

    if len(uv) < 3:
        return 1.0
    try:
        return float(ConvexHull(uv).volume)  # in 2-D, "volume" is the area
    except QhullError:
        return 1.0


def estimate(residuals: np.ndarray, uv: np.ndarray, visible: np.ndarray,
             robust: bool = True) -> PhotometricNoise:
    """The noise of one image from its lanes' residuals I(u_i) - c_i (S, 3), positions uv
    (S, 2) and visibility (S,); see the module docstring."""
    vis = np.asarray(visible, bool)
    C = np.linalg.norm(residuals, axis=1)
    if vis.sum() < 8:  # nothing to estimate from: the term is off for this image
        return PhotometricNoise(1.0, 1.0, 0.0, vis.astype(np.float64))
    b = max(float(np.median(C[vis])) / GAMMA3_MEDIAN, 1e-4)
    ell = correlation_length(residuals[vis], uv[vis])
    n_eff = float(np.clip(hull_area(uv[vis]) / (2 * np.pi * ell ** 2), 1.0, vis.sum()))
    w = 1.0 / (1.0 + (C / (GAMMA3_P99 * b)) ** 2) if robust else np.ones_like(C)
    return PhotometricNoise(b, ell, n_eff, np.where(vis, w, 0.0))
