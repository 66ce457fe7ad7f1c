import numpy as np
import pytest

from mi_face.nets.mesh.sampling import decimate, mesh_hierarchy, sampling_matrices

from .conftest import grid_mesh


def _edge_face_counts(F):
    key = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), 1)
    return np.unique(key, axis=0, return_counts=True)[1]


def test_decimate_keeps_a_manifold_subset():
    V, F = grid_mesh(12, wobble=0.1)
    kept, Fc = decimate(V, F, 36)
    assert len(kept) == 36 and len(np.unique(kept)) == 36
    assert Fc.min() >= 0 and Fc.max() < 36
    assert len(np.unique(Fc)) == 36                       # no vertex left without a face
    assert _edge_face_counts(Fc).max() <= 2               # every edge in at most two faces
    n = np.cross(V[kept][Fc[:, 1]] - V[kept][Fc[:, 0]], V[kept][Fc[:, 2]] - V[kept][Fc[:, 0]])
    assert (n[:, 2] > 0).all()                            # no triangle flipped
    corners = [0, 11, 132, 143]                           # the boundary quadrics keep corners
    assert set(corners) <= set(kept.tolist())


def test_up_of_down_is_identity_on_kept_vertices_and_exact_on_a_plane():
    V, F = grid_mesh(12)
    kept, Fc = decimate(V, F, 40)
    down, up = sampling_matrices(V, F, kept, Fc)
    x = np.random.default_rng(0).standard_normal((len(V), 5))
    np.testing.assert_allclose((up @ (down @ x))[kept], x[kept], atol=1e-12)
    np.testing.assert_allclose(np.asarray(up.sum(1)).ravel(), 1.0, atol=1e-12)
    assert (up.data >= 0).all()
    # Removed vertices lie in the coarse triangles of a flat mesh: barycentric re-insertion
    # reproduces every affine function of the position, the positions themselves included.
    np.testing.assert_allclose(up @ (down @ V), V, atol=1e-9)


def test_hierarchy_sizes_cache_and_full_resolution(tmp_path, monkeypatch):
    monkeypatch.setenv("MI_FACE_CACHE", str(tmp_path))
    V, F = grid_mesh(16, wobble=0.05)
    h = mesh_hierarchy(V, F, (4, 2))
    assert h.sizes() == [256, 64, 32]
    assert list(tmp_path.glob("mesh_sampling/*.npz"))
    h2 = mesh_hierarchy(V, F, (4, 2))                     # from the cache
    for a, b in zip(h.levels[1:], h2.levels[1:], strict=True):
        np.testing.assert_array_equal(a.kept, b.kept)
        np.testing.assert_array_equal(a.triangles, b.triangles)
        assert abs(a.up - b.up).max() == 0
    np.testing.assert_allclose(h.to_full(h.positions(2), 2)[:, :2], V[:, :2], atol=0.03)


def test_bad_meshes_are_refused():
    V, F = grid_mesh(6)
    with pytest.raises(ValueError, match="belong to no triangle"):
        mesh_hierarchy(np.vstack([V, [[5, 5, 5]]]), F, (2,), cache=False)
    with pytest.raises(ValueError, match=">= 1"):
        mesh_hierarchy(V, F, (0.5,), cache=False)
    with pytest.raises(ValueError, match="cannot decimate"):
        decimate(V, F, 100)
