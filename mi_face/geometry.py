"""Mesh and rigid-motion helpers in numpy: rotations, normals, adjacency, Laplacians, alignment.

Frames: a face model lives in the *model frame* (x to the viewer's right, y up, z out of the face
towards the viewer; millimetres). The camera frame follows OpenCV (x right, y down, z forward), so
a frontal face has the fixed rotation `MODEL_TO_OPENCV = diag(1, -1, -1)` on top of its pose.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    import scipy.sparse

# scipy.sparse is imported by the three functions that build sparse matrices: at module level
# it cost every `mi-face` command 0.3 s of start-up (this module loads with any face model).

MODEL_TO_OPENCV = np.diag([1.0, -1.0, -1.0])


def euler_to_matrix(angles: np.ndarray) -> np.ndarray:
    """Rotation matrices R = Rz(roll) Ry(yaw) Rx(pitch) for angles (..., 3) = (pitch, yaw, roll).

    Radians, axes of the model frame: pitch nods about x, yaw turns about y, roll tilts about z.
    """
    a = np.asarray(angles, dtype=np.float64)
    cx, cy, cz = np.cos(a[..., 0]), np.cos(a[..., 1]), np.cos(a[..., 2])
    sx, sy, sz = np.sin(a[..., 0]), np.sin(a[..., 1]), np.sin(a[..., 2])
    R = np.empty(a.shape[:-1] + (3, 3))
    R[..., 0, 0] = cz * cy
    R[..., 0, 1] = cz * sy * sx - sz * cx
    R[..., 0, 2] = cz * sy * cx + sz * sx
    R[..., 1, 0] = sz * cy
    R[..., 1, 1] = sz * sy * sx + cz * cx
    R[..., 1, 2] = sz * sy * cx - cz * sx
    R[..., 2, 0] = -sy
    R[..., 2, 1] = cy * sx
    R[..., 2, 2] = cy * cx
    return R


def matrix_to_euler(R: np.ndarray) -> np.ndarray:
    """Inverse of `euler_to_matrix` (yaw in [-pi/2, pi/2])."""
    R = np.asarray(R, dtype=np.float64)
    yaw = np.arcsin(np.clip(-R[..., 2, 0], -1.0, 1.0))
    pitch = np.arctan2(R[..., 2, 1], R[..., 2, 2])
    roll = np.arctan2(R[..., 1, 0], R[..., 0, 0])
    return np.stack([pitch, yaw, roll], axis=-1)


def triangulate_polygons(polys: np.ndarray) -> np.ndarray:
    """Split quads (a 4th index of -1 marks a triangle) into triangles, keeping the winding."""
    polys = np.asarray(polys)
    if polys.shape[1] == 3:
        return polys.astype(np.int64)
    quad = polys[:, 3] >= 0
    tris = [polys[:, [0, 1, 2]], polys[quad][:, [0, 2, 3]]]
    # Interleave so that triangle order follows polygon order (stable face ids per polygon).
    first, second = tris
    out = np.empty((len(first) + len(second), 3), dtype=np.int64)
    slot = np.arange(len(polys)) + np.concatenate([[0], np.cumsum(quad)[:-1]])
    out[slot] = first
    out[slot[quad] + 1] = second
    return out


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Un-normalised face normals (length = twice the triangle area)."""
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def vertex_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Area-weighted one-ring vertex normals; isolated vertices get (0, 0, 1)."""
    V = np.asarray(V, dtype=np.float64)
    fn = face_normals(V, F)
    n = np.zeros_like(V)
    for k in range(3):
        np.add.at(n, F[:, k], fn)
    length = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(length > 0, n / np.maximum(length, 1e-30), np.array([0.0, 0.0, 1.0]))
    return n


def one_ring_slots(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each vertex's one ring as a list: (ring (N, U) vertex ids, slot 0 the vertex itself,
    then its neighbours ascending, padded with the vertex; size (N,) entries used; slot
    (N, D, 2) the ring entry of each corner of the corner table `corners` (N, D, 2), -1
    where it is padded)."""
    N, D, _ = corners.shape
    flat = corners.reshape(N, 2 * D).astype(np.int64)
    valid = flat >= 0
    owner = np.broadcast_to(np.arange(N)[:, None], flat.shape)
    key = owner[valid] * N + flat[valid]  # (vertex, neighbour), sorted by vertex first
    uniq = np.unique(key)
    row = uniq // N
    count = np.bincount(row, minlength=N)
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    size = 1 + count
    ring = np.repeat(np.arange(N)[:, None], size.max(), 1)
    ring[row, 1 + np.arange(len(uniq)) - start[row]] = uniq % N
    slot = np.full(flat.shape, -1, np.int64)
    slot[valid] = 1 + np.searchsorted(uniq, key) - start[owner[valid]]
    return ring, size, slot.reshape(N, D, 2)


def edges(F: np.ndarray) -> np.ndarray:
    """Unique undirected edges (E, 2), smaller index first."""
    e = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    e.sort(axis=1)
    return np.unique(e, axis=0)


def adjacency(F: np.ndarray, n_vertices: int) -> scipy.sparse.csr_matrix:
    """Symmetric 0/1 vertex adjacency matrix."""
    import scipy.sparse as sp

    e = edges(F)
    ones = np.ones(len(e))
    A = sp.coo_matrix((ones, (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    return (A + A.T).tocsr()


def uniform_laplacian(F: np.ndarray, n_vertices: int) -> scipy.sparse.csr_matrix:
    """L = I - D^-1 A: (L x)_i is x_i minus the mean of its one-ring (thesis eq. 4.22)."""
    import scipy.sparse as sp

    A = adjacency(F, n_vertices)
    deg = np.asarray(A.sum(axis=1)).ravel()
    inv = np.where(deg > 0, 1.0 / np.maximum(deg, 1), 0.0)
    return (sp.identity(n_vertices, format="csr") - sp.diags(inv) @ A).tocsr()


def cotangent_laplacian(V: np.ndarray, F: np.ndarray) -> scipy.sparse.csr_matrix:
    """Symmetric cotangent Laplacian L (positive semi-definite): x^T L x is the Dirichlet energy."""
    import scipy.sparse as sp

    V = np.asarray(V, dtype=np.float64)
    n = len(V)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, o = F[:, (k + 1) % 3], F[:, (k + 2) % 3], F[:, k]
        u, w = V[i] - V[o], V[j] - V[o]
        area2 = np.maximum(np.linalg.norm(np.cross(u, w), axis=1), 1e-12)
        cot = np.einsum("ij,ij->i", u, w) / area2
        rows += [i, j]
        cols += [j, i]
        vals += [-0.5 * cot, -0.5 * cot]
    W = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n)).tocsr()
    return (sp.diags(-np.asarray(W.sum(axis=1)).ravel()) + W).tocsr()


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True):
    """Least-squares similarity (s, R, t) with dst ~ s R src + t (Umeyama 1991).

    Returns (s, R, t); with ``with_scale=False`` s is 1 (a rigid alignment).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError(f"umeyama needs two (N >= 3, 3) point sets, got {src.shape}, {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    cov = xd.T @ xs / len(src)
    U, S, Vt = np.linalg.svd(cov)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1.0
    R = U @ D @ Vt
    var_s = (xs**2).sum() / len(src)
    s = float(np.trace(np.diag(S) @ D) / var_s) if with_scale and var_s > 0 else 1.0
    t = mu_d - s * R @ mu_s
    return s, R, t


def align(src: np.ndarray, dst: np.ndarray, with_scale: bool = True) -> np.ndarray:
    """`src` moved onto `dst` by the best similarity (or rigid) transform."""
    s, R, t = umeyama(src, dst, with_scale)
    return s * np.asarray(src, dtype=np.float64) @ R.T + t


def orient_outward(V: np.ndarray, F: np.ndarray, front: np.ndarray | None = None) -> np.ndarray:
    """Triangles with a winding whose normals face out of the face (+z in the model frame).

    A closed head is checked by its signed volume, an open face mask by the mean normal of
    `front` vertices (default: all). Returns F, flipped when needed.
    """
    V = np.asarray(V, dtype=np.float64)
    fn = face_normals(V, F)
    centroid = V[F].mean(axis=1)
    volume = np.einsum("ij,ij->", centroid - V.mean(0), fn)
    n = vertex_normals(V, F)
    facing = n[front].mean(0)[2] if front is not None else n.mean(0)[2]
    # Signed volume decides for closed or mostly closed meshes; for masks the +z test is reliable.
    score = facing if abs(facing) > 0.2 else volume
    return F if score >= 0 else F[:, ::-1].copy()
