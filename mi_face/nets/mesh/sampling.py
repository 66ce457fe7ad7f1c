"""Mesh down- and up-sampling matrices by quadric-error decimation (CoMA, Ranjan et al. 2018).

Each level keeps a subset of the previous level's vertices: the decimation is a sequence of
half-edge collapses u -> v (v stays where it is), ordered by the Garland-Heckbert quadric error
of v under the merged quadrics of u and v. So

    down  D_l in {0,1}^{n_l x n_(l-1)}   selects the kept vertices,
    up    U_l in R^{n_(l-1) x n_l}       re-adds every removed vertex at the barycentric
                                         coordinates of its closest point on the coarse mesh
                                         (kept vertices map to themselves),

and U_l D_l x = x on the kept vertices for any signal x. The matrices depend only on the
template and the ratios; `mesh_hierarchy` caches them under `resources.cache_dir()`.
"""

from __future__ import annotations

import hashlib
import heapq
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ...fileio import atomic_path
from ...resources import cache_dir

_VERSION = 2
_BOUNDARY_WEIGHT = 100.0  # boundary-preserving planes, relative to the face planes (G-H 1997)
_MIN_QUALITY = 0.05       # no collapse may leave a sliver triangle (quality below)


@dataclass(frozen=True)
class MeshLevel:
    """One resolution: its triangles and, from the finer level above, the maps to it."""

    triangles: np.ndarray          # (m, 3) into this level's vertices
    kept: np.ndarray | None        # (n_l,) indices into the finer level; None at level 0
    down: sp.csr_matrix | None     # (n_l, n_(l-1)) selection
    up: sp.csr_matrix | None       # (n_(l-1), n_l) barycentric re-insertion

    @property
    def n_vertices(self) -> int:
        return int(self.triangles.max()) + 1 if self.kept is None else len(self.kept)


@dataclass(frozen=True)
class MeshHierarchy:
    """Level 0 is the template; level l has about n_0 / prod(ratios[:l]) vertices."""

    template: np.ndarray           # (n_0, 3) template positions
    levels: tuple[MeshLevel, ...]
    ratios: tuple[float, ...]

    def vertex_ids(self, level: int) -> np.ndarray:
        """The template vertices that survive to `level` (indices into level 0)."""
        ids = np.arange(len(self.template))
        for lv in self.levels[1:level + 1]:
            ids = ids[lv.kept]
        return ids

    def positions(self, level: int) -> np.ndarray:
        """The template's positions at `level` (a subset of its vertices)."""
        return self.template[self.vertex_ids(level)]

    def sizes(self) -> list[int]:
        return [len(self.template)] + [len(lv.kept) for lv in self.levels[1:]]

    def to_full(self, signal: np.ndarray, level: int) -> np.ndarray:
        """Up-sample a per-vertex signal from `level` to level 0."""
        x = signal
        for lv in reversed(self.levels[1:level + 1]):
            x = lv.up @ x
        return x


# -- quadric-error decimation -------------------------------------------------------------------
def _face_quadrics(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Per-vertex sums of the area-weighted plane quadrics K_p = p p^T, plus boundary planes."""
    e1, e2 = V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]
    n = np.cross(e1, e2)
    area = 0.5 * np.linalg.norm(n, axis=1)
    n = n / np.maximum(2 * area, 1e-30)[:, None]
    p = np.concatenate([n, -(n * V[F[:, 0]]).sum(1, keepdims=True)], 1)
    K = area[:, None, None] * p[:, :, None] * p[:, None, :]
    Q = np.zeros((len(V), 4, 4))
    for c in range(3):
        np.add.at(Q, F[:, c], K)
    # Boundary edges get a plane through the edge, perpendicular to its face, so that the
    # open border of a face mask is kept in place (Garland & Heckbert 1997, sec. 6).
    half, face_of, b = _half_edges(F)
    if b.any():
        a, c = half[b, 0], half[b, 1]
        d = V[c] - V[a]
        length = np.linalg.norm(d, axis=1)
        m = np.cross(d, n[face_of[b]])
        m = m / np.maximum(np.linalg.norm(m, axis=1), 1e-30)[:, None]
        pb = np.concatenate([m, -(m * V[a]).sum(1, keepdims=True)], 1)
        Kb = (_BOUNDARY_WEIGHT * length ** 2)[:, None, None] * pb[:, :, None] * pb[:, None, :]
        np.add.at(Q, a, Kb)
        np.add.at(Q, c, Kb)
    return Q


def _half_edges(F: np.ndarray):
    """(half-edges (3m, 2), their faces (3m,), on-boundary mask (3m,)): a boundary edge
    belongs to one triangle only."""
    half = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    _, inv, count = np.unique(np.sort(half, 1), axis=0, return_inverse=True,
                              return_counts=True)
    return half, np.tile(np.arange(len(F)), 3), count[inv.ravel()] == 1


def _boundary_vertices(F: np.ndarray, n: int) -> np.ndarray:
    half, _, b = _half_edges(F)
    on = np.zeros(n, bool)
    on[half[b].ravel()] = True
    return on


def decimate(V: np.ndarray, F: np.ndarray, n_target: int) -> tuple[np.ndarray, np.ndarray]:
    """Half-edge-collapse decimation to `n_target` vertices.

    Returns (kept, triangles): the kept vertex indices (sorted) and the coarse triangles
    indexed into `kept`. Collapses that would flip a triangle or break the link condition
    (make the surface non-manifold) are skipped; a boundary vertex only collapses along the
    boundary.
    """
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    n = len(V)
    if not 3 <= n_target <= n:
        raise ValueError(f"cannot decimate {n} vertices to {n_target}")
    Q = _face_quadrics(V, F)
    boundary = _boundary_vertices(F, n)
    faces = [list(f) for f in F]
    alive_face = np.ones(len(F), bool)
    faces_of: list[set[int]] = [set() for _ in range(n)]
    for i, f in enumerate(F):
        for v in f:
            faces_of[v].add(i)
    nbrs: list[set[int]] = [set() for _ in range(n)]
    for a, b in np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]):
        nbrs[a].add(b)
        nbrs[b].add(a)
    stamp = np.zeros(n, np.int64)
    alive = np.ones(n, bool)
    Vh = np.concatenate([V, np.ones((n, 1))], 1)

    def cost(u: int, v: int) -> float:
        if boundary[u] and not boundary[v]:
            return np.inf
        return float(Vh[v] @ (Q[u] + Q[v]) @ Vh[v])

    heap: list[tuple[float, int, int, int, int]] = []

    def push(u: int) -> None:
        for w in nbrs[u]:
            for a, b in ((u, w), (w, u)):
                c = cost(a, b)
                if np.isfinite(c):
                    heapq.heappush(heap, (c, a, b, stamp[a], stamp[b]))

    for u in range(n):
        push(u)

    def normal(f) -> np.ndarray:
        return np.cross(V[f[1]] - V[f[0]], V[f[2]] - V[f[0]])

    def quality(f, n) -> float:
        """4 sqrt(3) area / sum of squared edges: 1 for equilateral, 0 for a sliver."""
        e = ((V[f[1]] - V[f[0]]) ** 2).sum() + ((V[f[2]] - V[f[1]]) ** 2).sum() + \
            ((V[f[0]] - V[f[2]]) ** 2).sum()
        return 2 * np.sqrt(3) * np.linalg.norm(n) / max(e, 1e-30)

    def collapsible(u: int, v: int) -> bool:
        shared = faces_of[u] & faces_of[v]
        if len(nbrs[u] & nbrs[v]) != len(shared):
            return False                      # link condition
        for fi in faces_of[u] - shared:       # the faces that move with u must not flip
            f = faces[fi]                     # (turn by more than 60 degrees) or degenerate
            g = [v if x == u else x for x in f]
            n0, n1 = normal(f), normal(g)
            if n0 @ n1 <= 0.5 * np.linalg.norm(n0) * np.linalg.norm(n1) or \
                    quality(g, n1) < _MIN_QUALITY:
                return False
        return True

    count = n
    while count > n_target and heap:
        _, u, v, su, sv = heapq.heappop(heap)
        if not (alive[u] and alive[v]) or su != stamp[u] or sv != stamp[v] or v not in nbrs[u]:
            continue
        if not collapsible(u, v):
            continue
        for fi in list(faces_of[u]):
            f = faces[fi]
            if v in f:                        # the edge's own triangles vanish
                alive_face[fi] = False
                for x in f:
                    faces_of[x].discard(fi)
            else:
                faces[fi] = [v if x == u else x for x in f]
                faces_of[v].add(fi)
        for w in nbrs[u]:
            nbrs[w].discard(u)
            if w != v:
                nbrs[w].add(v)
                nbrs[v].add(w)
        nbrs[v].discard(u)
        nbrs[u] = set()
        faces_of[u] = set()
        alive[u] = False
        Q[v] += Q[u]
        boundary[v] = boundary[v] or boundary[u]
        stamp[v] += 1
        count -= 1
        push(v)
    if count > n_target:
        raise ValueError(f"decimation stopped at {count} vertices (target {n_target}): no "
                         "collapse keeps the surface manifold")
    kept = np.flatnonzero(alive)
    index = np.full(n, -1, np.int64)
    index[kept] = np.arange(len(kept))
    tri = index[np.asarray([faces[i] for i in np.flatnonzero(alive_face)], np.int64)]
    return kept, tri


# -- up-sampling: barycentric re-insertion --------------------------------------------------------
def _closest_on(P, Vc, Fc, pi, ti):
    """Per point, the closest of its candidate triangles (pairs pi, ti): (triangle, point)."""
    from trimesh.triangles import closest_point

    c = closest_point(Vc[Fc[ti]], P[pi])
    d = ((c - P[pi]) ** 2).sum(1)
    order = np.lexsort((d, pi))
    first = order[np.r_[True, pi[order][1:] != pi[order][:-1]]]
    return ti[first], c[first], np.sqrt(d[first])


def _closest_point_barycentric(P: np.ndarray, Vc: np.ndarray, Fc: np.ndarray,
                               k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """For each point, the closest coarse triangle and the barycentric coordinates of the
    closest point on it. Exact: a first guess from the triangles around the k nearest coarse
    vertices bounds the distance d; then every triangle whose bounding sphere comes within d
    is tried."""
    from trimesh.triangles import points_to_barycentric

    k = min(k, len(Vc))
    _, near = cKDTree(Vc).query(P, k=k)
    near = near.reshape(len(P), k)
    incident = sp.csr_matrix((np.ones(Fc.size), (Fc.ravel(), np.repeat(np.arange(len(Fc)), 3))),
                             shape=(len(Vc), len(Fc)))
    guess = [np.unique(incident[row].indices) for row in near]
    pi = np.concatenate([np.full(len(g), i) for i, g in enumerate(guess)])
    _, _, d = _closest_on(P, Vc, Fc, pi, np.concatenate(guess))
    centre = Vc[Fc].mean(1)
    radius = np.linalg.norm(Vc[Fc] - centre[:, None], axis=-1).max(1)
    tree = cKDTree(centre)
    cand = [np.asarray(c, np.int64) for c in
            tree.query_ball_point(P, d + radius.max() + 1e-12)]
    cand = [c[np.linalg.norm(centre[c] - P[i], axis=1) - radius[c] <= d[i] + 1e-12]
            for i, c in enumerate(cand)]
    pi = np.concatenate([np.full(len(c), i) for i, c in enumerate(cand)])
    best, point, _ = _closest_on(P, Vc, Fc, pi, np.concatenate(cand))
    bary = np.clip(points_to_barycentric(Vc[Fc[best]], point), 0.0, None)
    return best, bary / bary.sum(1, keepdims=True)


def sampling_matrices(V: np.ndarray, F: np.ndarray, kept: np.ndarray, Fc: np.ndarray):
    """(down, up) between a mesh (V, F) and its decimation (kept, Fc)."""
    n, nc = len(V), len(kept)
    down = sp.csr_matrix((np.ones(nc), (np.arange(nc), kept)), shape=(nc, n))
    removed = np.setdiff1d(np.arange(n), kept)
    rows, cols, vals = [kept], [np.arange(nc)], [np.ones(nc)]
    if len(removed):
        tri, bary = _closest_point_barycentric(V[removed], V[kept], Fc)
        rows.append(np.repeat(removed, 3))
        cols.append(Fc[tri].ravel())
        vals.append(bary.ravel())
    up = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                       shape=(n, nc))
    return down, up


def _key(V: np.ndarray, F: np.ndarray, ratios) -> str:
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(V, np.float64).tobytes())
    h.update(np.ascontiguousarray(F, np.int64).tobytes())
    h.update(repr((_VERSION, tuple(float(r) for r in ratios))).encode())
    return h.hexdigest()[:16]


def mesh_hierarchy(V: np.ndarray, F: np.ndarray, ratios, cache: bool = True) -> MeshHierarchy:
    """Decimate (V, F) by each ratio in turn (e.g. (4, 4, 4, 4) as CoMA), cached per topology."""
    V = np.asarray(V, np.float64)
    F = np.asarray(F, np.int64)
    ratios = tuple(float(r) for r in ratios)
    if any(r < 1 for r in ratios):
        raise ValueError(f"down-sampling ratios must be >= 1, got {ratios}")
    if F.ndim != 2 or F.shape[1] != 3 or F.min() < 0 or F.max() >= len(V):
        raise ValueError("triangles must be (m, 3) indices into the vertices")
    unused = len(V) - len(np.unique(F))
    if unused:
        raise ValueError(f"{unused} vertices belong to no triangle; drop them first "
                         "(they could never be decimated)")
    path = cache_dir() / "mesh_sampling" / f"{_key(V, F, ratios)}.npz"
    if cache and path.is_file():
        return _load(path, V, ratios)
    levels = [MeshLevel(F, None, None, None)]
    Vl, Fl = V, F
    for r in ratios:
        kept, Fc = decimate(Vl, Fl, max(3, int(np.ceil(len(Vl) / r))))
        down, up = sampling_matrices(Vl, Fl, kept, Fc)
        levels.append(MeshLevel(Fc, kept, down, up))
        Vl, Fl = Vl[kept], Fc
    h = MeshHierarchy(V, tuple(levels), ratios)
    if cache:
        _save(path, h)
    return h


def _save(path, h: MeshHierarchy) -> None:
    arrays = {"F0": h.levels[0].triangles}
    for i, lv in enumerate(h.levels[1:], 1):
        up = lv.up.tocoo()
        arrays.update({f"F{i}": lv.triangles, f"kept{i}": lv.kept, f"up_row{i}": up.row,
                       f"up_col{i}": up.col, f"up_val{i}": up.data,
                       f"up_shape{i}": np.asarray(up.shape)})
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)


def _load(path, V: np.ndarray, ratios) -> MeshHierarchy:
    with np.load(path) as z:
        levels = [MeshLevel(z["F0"], None, None, None)]
        for i in range(1, len(ratios) + 1):
            kept = z[f"kept{i}"]
            n = int(z[f"up_shape{i}"][0])
            up = sp.csr_matrix((z[f"up_val{i}"], (z[f"up_row{i}"], z[f"up_col{i}"])),
                               shape=tuple(z[f"up_shape{i}"]))
            down = sp.csr_matrix((np.ones(len(kept)), (np.arange(len(kept)), kept)),
                                 shape=(len(kept), n))
            levels.append(MeshLevel(z[f"F{i}"], kept, down, up))
    return MeshHierarchy(V, tuple(levels), ratios)
