"""Robust data weights for Opt's photometric term (docs/notes/fitting-log.md).

What the SH-Lambertian model cannot explain (an eye, hair, a highlight, the background where
the silhouette bleeds into it) leaves residuals far beyond the image's typical one, and under
the l2,1 norm each still pulls with unit force. A Cauchy weight per lane,

    w_i = 1 / (1 + (||r_i|| / (c b))^2),

takes that pull away smoothly. b is the residuals' scale, estimated per image from the
residuals themselves at the start of every Gauss-Newton step: the l2,1 norm is the likelihood
of a 3-D Laplace law, exp(-||r|| / b), whose norm ||r|| / b is Gamma(3, 1)-distributed, so
b = median ||r|| / 2.674 (Gamma(3, 1)'s median). c b is that law's 99th percentile (c = 8.406):
the median residual keeps 91 % of its weight, one at the 99th percentile half, one ten times
the median 9 %. The weights are held
constant within the step (as the IRLS weights of eq. 4.11 are), so its energy comparison is
exact.

(Measured and removed, commit 87101ba: term weights from a noise model with an effective
sample count from the residuals' correlation length; they weighed the photometric term 4x more
than the thesis' ratios and fitted worse, `benchmarks/results/opt_effects_ict_weights.json`.)
"""

from __future__ import annotations

import numpy as np

GAMMA3_MEDIAN = 2.674  # median of Gamma(3, 1): ||r|| / b for a 3-D Laplace residual
GAMMA3_P99 = 8.406  # its 99th percentile


def residual_scale(residuals: np.ndarray, visible: np.ndarray) -> float:
    """b of the visible lanes' residuals (S, 3); 0 when fewer than 8 lanes are visible."""
    vis = np.asarray(visible, bool)
    if vis.sum() < 8:
        return 0.0
    return float(np.median(np.linalg.norm(residuals[vis], axis=1))) / GAMMA3_MEDIAN


def robust_lane_weights(residuals: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(S,) Cauchy weights of the lanes' residuals I(u_i) - c_i (S, 3); 1 on every lane when
    there are too few visible lanes to estimate a scale from."""
    b = residual_scale(residuals, visible)
    if b <= 0:
        return np.ones(len(residuals))
    C = np.linalg.norm(residuals, axis=1)
    return 1.0 / (1.0 + (C / (GAMMA3_P99 * b)) ** 2)
