import numpy as np
import pytest

from mi_face import geometry


def test_euler_matrix_is_a_rotation_and_inverts():
    rng = np.random.default_rng(0)
    a = rng.uniform(-1.2, 1.2, size=(50, 3))
    R = geometry.euler_to_matrix(a)
    assert np.allclose(R @ np.swapaxes(R, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(np.linalg.det(R), 1.0)
    assert np.allclose(geometry.matrix_to_euler(R), a, atol=1e-10)


def test_euler_axes():
    # Yaw turns the face (+z) towards +x; pitch tilts +z towards -y; roll turns +x towards +y.
    R = geometry.euler_to_matrix([0, np.pi / 2, 0])
    assert np.allclose(R @ [0, 0, 1], [1, 0, 0], atol=1e-12)
    R = geometry.euler_to_matrix([np.pi / 2, 0, 0])
    assert np.allclose(R @ [0, 0, 1], [0, -1, 0], atol=1e-12)
    R = geometry.euler_to_matrix([0, 0, np.pi / 2])
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_triangulate_keeps_winding_and_order():
    quads = np.array([[0, 1, 2, 3], [4, 5, 6, -1]])
    tris = geometry.triangulate_polygons(quads)
    assert tris.tolist() == [[0, 1, 2], [0, 2, 3], [4, 5, 6]]


def _sphere(n=20):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_vertex_normals_of_sphere_are_radial():
    V, F = _sphere()
    n = geometry.vertex_normals(V, F)
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)
    assert np.min(np.einsum("ij,ij->i", n, V / np.linalg.norm(V, axis=1, keepdims=True))) > 0.99


def test_vertex_normals_are_area_weighted():
    # Vertex 0 is shared by a big triangle (normal +z) and a small one (normal +x).
    V = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 1], [0, -1, 0.0]])
    F = np.array([[0, 1, 2], [0, 3, 4]])
    n = geometry.vertex_normals(V, F)[0]
    big = np.array([0, 0, 100.0])
    small = np.cross(V[3] - V[0], V[4] - V[0])
    expect = (big + small) / np.linalg.norm(big + small)
    assert np.allclose(n, expect)


def test_umeyama_recovers_similarity():
    rng = np.random.default_rng(1)
    X = rng.normal(size=(100, 3))
    R = geometry.euler_to_matrix([0.3, -0.5, 0.2])
    Y = 1.7 * X @ R.T + [1, 2, 3]
    s, R2, t = geometry.umeyama(X, Y)
    assert s == pytest.approx(1.7)
    assert np.allclose(R2, R)
    assert np.allclose(t, [1, 2, 3])
    assert np.allclose(geometry.align(X, Y), Y)
    s, _, _ = geometry.umeyama(X, Y, with_scale=False)
    assert s == 1.0


def test_umeyama_rejects_bad_shapes():
    with pytest.raises(ValueError):
        geometry.umeyama(np.zeros((2, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError):
        geometry.umeyama(np.zeros((5, 3)), np.zeros((4, 3)))


def test_laplacians():
    V, F = _sphere()
    L = geometry.uniform_laplacian(F, len(V))
    assert np.allclose(L @ np.ones(len(V)), 0)
    C = geometry.cotangent_laplacian(V, F)
    assert abs(C - C.T).max() < 1e-12
    assert np.allclose(C @ np.ones(len(V)), 0)
    x = np.random.default_rng(0).normal(size=len(V))
    assert x @ (C @ x) > 0
    # Dirichlet energy of the coordinate functions is the surface area (x^T L x summed / ...).
    area = 0.5 * np.linalg.norm(geometry.face_normals(V, F), axis=1).sum()
    energy = sum(V[:, k] @ (C @ V[:, k]) for k in range(3))
    assert energy == pytest.approx(2 * area, rel=1e-2)


def test_adjacency_is_symmetric_and_counts_edges():
    V, F = _sphere()
    A = geometry.adjacency(F, len(V))
    assert (A != A.T).nnz == 0
    assert A.nnz == 2 * len(geometry.edges(F))


def test_orient_outward_flips_inward_mesh():
    V, F = _sphere()
    assert np.array_equal(geometry.orient_outward(V, F), F)
    flipped = F[:, ::-1]
    assert np.array_equal(geometry.orient_outward(V, flipped), F)


def test_one_ring_slots_list_each_ring_and_where_each_corner_sits():
    """On an open grid (boundary, corner and interior vertices): the ring is the vertex and
    its edge neighbours, and each corner of the corner table points at its own entry."""
    from mi_face.integrators.device_model import vertex_face_corners, vertex_face_incidence

    n = 4
    idx = np.arange(n * n).reshape(n, n)
    F = np.concatenate([np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:]], -1).reshape(-1, 3),
                        np.stack([idx[:-1, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 3)])
    corners = vertex_face_corners(F, vertex_face_incidence(F, n * n))
    ring, size, slot = geometry.one_ring_slots(corners)
    E = geometry.edges(F)
    for v in range(n * n):
        neighbours = sorted(set(E[E[:, 0] == v, 1]) | set(E[E[:, 1] == v, 0]))
        assert ring[v, 0] == v and list(ring[v, 1:size[v]]) == neighbours
        assert np.all(ring[v, size[v]:] == v)
        used = corners[v, :, 0] >= 0
        assert np.array_equal(ring[v][slot[v][used]], corners[v][used])
        assert np.all(slot[v][~used] == -1)
    assert sorted(set(size)) == [3, 4, 5, 7]  # corner, corner on the diagonal, edge, interior
