"""Meshes with per-vertex colours as files: binary little-endian PLY (uchar RGB) and OBJ with
the common `v x y z r g b` colour extension (sRGB in [0, 1]), as MeshLab, Blender, trimesh and
Open3D read them.

Written directly rather than through trimesh, whose import (networkx and its graph tools)
cost a cold `mi-face fit` 0.66 s of its start-up for two fixed formats."""

from __future__ import annotations

import os

import numpy as np

from ..fileio import atomic_path


def write_ply(path: str | os.PathLike, vertices: np.ndarray, triangles: np.ndarray,
              colors_srgb8: np.ndarray) -> None:
    """Vertices (N, 3), triangles (F, 3) and sRGB colours (N, 3) uint8, atomically."""
    V = np.asarray(vertices, dtype="<f4")
    F = np.asarray(triangles)
    header = (f"ply\nformat binary_little_endian 1.0\nelement vertex {len(V)}\n"
              "property float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              f"element face {len(F)}\nproperty list uchar int vertex_indices\nend_header\n")
    vert = np.empty(len(V), dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    vert["p"], vert["c"] = V, colors_srgb8
    face = np.empty(len(F), dtype=[("n", "u1"), ("v", "<i4", 3)])
    face["n"], face["v"] = 3, F
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header.encode("ascii"))
        f.write(vert.tobytes())
        f.write(face.tobytes())


def write_obj(path: str | os.PathLike, vertices: np.ndarray, triangles: np.ndarray,
              colors_srgb8: np.ndarray) -> None:
    """Vertices (N, 3) with sRGB colours (N, 3) uint8 as `v x y z r g b`, 1-based faces."""
    V = np.asarray(vertices, dtype=np.float64)
    rows = np.concatenate([V, np.asarray(colors_srgb8, np.float64) / 255.0], 1)
    text = ("v %.8f %.8f %.8f %.6f %.6f %.6f\n" * len(V)) % tuple(rows.ravel()) + \
        ("f %d %d %d\n" * len(triangles)) % tuple((np.asarray(triangles) + 1).ravel().tolist())
    with atomic_path(path) as tmp:
        tmp.write_text(text)
