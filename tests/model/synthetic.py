"""Small face-like meshes for importer tests (written in each format's exact layout)."""

from __future__ import annotations

import numpy as np


def face_patch(rows: int = 14, cols: int = 12, width_mm: float = 150.0):
    """A curved grid patch ~`width_mm` wide facing +z: (V (N, 3) mm, quads (Q, 4), tris)."""
    th = np.linspace(-1.2, 1.2, cols)
    ph = np.linspace(-0.9, 0.9, rows)
    T, P = np.meshgrid(th, ph)
    r = width_mm / 2 / np.sin(1.2)
    V = np.stack([r * np.sin(T) * np.cos(P), r * np.sin(P), r * np.cos(T) * np.cos(P)], -1)
    V = V[::-1].reshape(-1, 3)  # top row first
    idx = np.arange(rows * cols).reshape(rows, cols)
    a, b, c, d = idx[:-1, :-1], idx[:-1, 1:], idx[1:, 1:], idx[1:, :-1]
    # Counter-clockwise seen from +z (rows run downwards after the flip).
    quads = np.stack([a, d, c, b], -1).reshape(-1, 4)
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    return V, quads, tris


def landmarks_for(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).choice(n, size=68, replace=True)


def orthonormal_basis(n3: int, k: int, seed: int = 0) -> np.ndarray:
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(n3, k)))
    return q
