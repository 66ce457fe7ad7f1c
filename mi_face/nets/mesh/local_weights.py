"""Local weight maps for the locally weighted AE by sparse NMF (000 ch. IV.B).

000 factorises the coarsest template's vertex matrix, V ~ W H with W (P x K) >= 0, and uses
W as K soft part masks. A (P x 3) position matrix cannot carry rank K > 3, so here the
non-negative matrix factorised is the template's spatial affinity next to how each vertex moves
in the training meshes:

    X = [ exp(-|v_p - v_q|^2 / 2 s^2)  |  g * |x_(s,p) - mean_p| / max ]   (P x (P + S)),

the affinity making parts spatially compact, the displacement columns grouping vertices that
move together (the mouth with the jaw, the brows). scikit-learn's NMF with an l1 penalty on W
gives the sparse parts; each row is then normalised to sum to one, so every coarse vertex is a
convex mix of the part codes.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.spatial.distance import cdist


def local_weights(template: np.ndarray, meshes: np.ndarray | None, parts: int = 4,
                  sparsity: float = 1e-3, bandwidth: float = 0.25, motion_gain: float = 1.0,
                  seed: int = 0) -> np.ndarray:
    """(P, K) non-negative weights, rows summing to one.

    template (P, 3) coarsest positions; meshes (S, P, 3) training meshes at that level or None;
    bandwidth s as a fraction of the template's bounding-box diagonal; sparsity the l1 weight
    on W (scikit-learn's alpha_W with l1_ratio 1).
    """
    from sklearn.decomposition import NMF

    template = np.asarray(template, np.float64)
    P = len(template)
    if not 1 <= parts <= P:
        raise ValueError(f"cannot split {P} coarse vertices into {parts} parts")
    diag = np.linalg.norm(np.ptp(template, 0))
    X = [np.exp(-cdist(template, template, "sqeuclidean") / (2 * (bandwidth * diag) ** 2))]
    if meshes is not None and len(meshes):
        d = np.linalg.norm(np.asarray(meshes, np.float64) - template, axis=-1).T   # (P, S)
        X.append(motion_gain * d / max(d.max(), 1e-12))
    X = np.concatenate(X, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # convergence chatter; the result is checked below
        W = NMF(parts, init="nndsvda", alpha_W=sparsity, alpha_H=0.0, l1_ratio=1.0,
                max_iter=2000, random_state=seed).fit_transform(X)
    W = np.maximum(W, 0.0)
    empty = W.sum(1) <= 1e-12
    if empty.all():
        raise ValueError("NMF gave all-zero weights: lower the sparsity")
    if empty.any():        # a vertex no part covers takes the weights of its nearest covered one
        full = np.flatnonzero(~empty)
        near = cdist(template[empty], template[full]).argmin(1)
        W[empty] = W[full[near]]
    return (W / W.sum(1, keepdims=True)).astype(np.float32)


def part_regions(weights: np.ndarray) -> np.ndarray:
    """(N,) the dominant part of each vertex."""
    return np.asarray(weights).argmax(1)
