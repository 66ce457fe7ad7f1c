"""Small meshes for the mesh-AE tests: a flat grid and a 16x-decimated built-in face."""

from __future__ import annotations

import numpy as np
import pytest


def grid_mesh(n: int = 12, wobble: float = 0.0):
    """(V, F): an n x n vertex grid in the plane z = wobble * sin(...), two triangles a cell."""
    u, v = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n), indexing="ij")
    V = np.stack([u.ravel(), v.ravel(), wobble * np.sin(3 * u.ravel()) * np.cos(2 * v.ravel())],
                 1)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    F = np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])
    return V, F


@pytest.fixture(scope="session")
def mesh_data(builtin, tmp_path_factory):
    """A tiny dataset: 3 identities x (neutral + 17 expressions), face decimated 16x."""
    from mi_face.nets.mesh.data import generate

    ds = generate(builtin, identities=3, intensities=1, decimation=16, seed=0)
    path = tmp_path_factory.mktemp("mesh_ae") / "data.npz"
    ds.save(path)
    return ds, path
