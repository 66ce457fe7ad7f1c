"""PCA of a few hundred samples of a high-dimensional vector (meshes, albedo maps)."""

from __future__ import annotations

import numpy as np


def sigma_scaled_pca(X: np.ndarray, k: int, rel_tol: float = 1e-6):
    """(mean (D,), basis (k', D), sigma (k',)) of samples X (S, D), with basis rows scaled by
    their standard deviation, so that mean + basis.T @ c, c ~ N(0, I), has the sample covariance.

    Uses the S x S Gram matrix (S << D), which is much cheaper than an SVD of X.
    """
    X = np.asarray(X, dtype=np.float64)
    mean = X.mean(0)
    Xc = X - mean
    G = Xc @ Xc.T
    w, U = np.linalg.eigh(G)
    order = np.argsort(w)[::-1]
    w, U = np.clip(w[order], 0, None), U[:, order]
    keep = min(k, int(np.sum(w > rel_tol * max(w[0], 1e-300))))
    s = np.sqrt(w[:keep])
    directions = (U[:, :keep].T @ Xc) / s[:, None]  # orthonormal rows
    sigma = s / np.sqrt(len(X) - 1)
    return mean, directions * sigma[:, None], sigma
