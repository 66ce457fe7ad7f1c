"""Surrey Face Model / eos importer (`sfm_shape_*.bin`, cereal BinaryArchive, little-endian).

Layout (eos `MorphableModel`): uint32 class version; PcaModel shape; PcaModel colour;
vector<array<double, 2>> texture coordinates. A PcaModel is the mean, the orthonormal basis and
the eigenvalues (each an Eigen matrix: int32 rows, int32 cols, float32 values column-major),
then vector<array<int32, 3>> triangles. A vector is a uint64 count then its items. Versions
2-4 append an optional expression model (bool, then the variant index: 0 = PcaModel,
1 = blendshapes) and further optional fields that this importer does not need.
A blendshapes file (`expression_blendshapes_*.bin`) is vector<(string name, VectorXf delta)>;
a string is a uint64 length then its bytes.
The model is in millimetres; eos ships iBUG landmark mappings (`ibug_to_sfm.txt`) separately.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..errors import ModelFileError
from .assemble import assemble
from .face_model import FaceModel
from .landmark_files import read_landmark_indices

LICENSE = "Surrey Face Model, University of Surrey; see its licence for terms"
MAX_COUNT = 1 << 28  # sanity bound on counts read from the file


class _Reader:
    def __init__(self, data: bytes, path: Path):
        self.data, self.pos, self.path = data, 0, path

    def take(self, n: int) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise ModelFileError(f"{self.path}: truncated file (needed {n} bytes at offset "
                                 f"{self.pos}, file has {len(self.data)})")
        b = self.data[self.pos:self.pos + n]
        self.pos += n
        return b

    def scalar(self, fmt: str):
        return struct.unpack("<" + fmt, self.take(struct.calcsize(fmt)))[0]

    def count(self) -> int:
        n = self.scalar("Q")
        if n > MAX_COUNT:
            raise ModelFileError(f"{self.path}: implausible element count {n} (corrupt file?)")
        return n

    def matrix(self) -> np.ndarray:
        rows, cols = self.scalar("i"), self.scalar("i")
        if rows < 0 or cols < 0 or rows * cols > MAX_COUNT:
            raise ModelFileError(f"{self.path}: implausible matrix size {rows} x {cols}")
        a = np.frombuffer(self.take(4 * rows * cols), dtype="<f4")
        return a.reshape(cols, rows).T.astype(np.float64)  # column-major

    def string(self) -> str:
        return self.take(self.count()).decode("utf-8", errors="replace")

    def pca_model(self):
        mean, basis, eigen = self.matrix(), self.matrix(), self.matrix()
        n_tri = self.count()
        tris = np.frombuffer(self.take(12 * n_tri), dtype="<i4").reshape(n_tri, 3)
        return mean.ravel(), basis, eigen.ravel(), tris.astype(np.int64)


def _basis(mean, basis, eigen, path, what) -> np.ndarray:
    n3 = mean.size
    if basis.shape[0] != n3 or basis.shape[1] != eigen.size:
        raise ModelFileError(f"{path}: {what} basis {basis.shape} does not match mean ({n3}) "
                             f"and {eigen.size} eigenvalues")
    if np.any(eigen < 0):
        raise ModelFileError(f"{path}: {what} eigenvalues must be >= 0")
    return (basis * np.sqrt(eigen)[None]).T.reshape(-1, n3 // 3, 3)


def read_blendshapes(path, n_vertices: int):
    """(names, (K, N, 3) deltas) from an eos blendshapes file."""
    path = Path(path)
    r = _Reader(_read_bytes(path), path)
    names, deltas = [], []
    for _ in range(r.count()):
        names.append(r.string())
        d = r.matrix().ravel()
        if d.size != 3 * n_vertices:
            raise ModelFileError(f"{path}: blendshape {names[-1]!r} has {d.size} values; the "
                                 f"model has {n_vertices} vertices")
        deltas.append(d.reshape(n_vertices, 3))
    return names, np.stack(deltas) if deltas else np.zeros((0, n_vertices, 3))


def _read_bytes(path: Path) -> bytes:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file") from None
    except OSError as e:
        raise ModelFileError(f"{path}: cannot read ({e})") from None


def load_sfm(path, blendshapes=None, landmarks=None, units: str | None = None) -> FaceModel:
    path = Path(path)
    r = _Reader(_read_bytes(path), path)
    version = r.scalar("I")
    if not 0 <= version <= 4:
        raise ModelFileError(f"{path}: unknown eos model version {version} (not an SFM .bin?)")
    s_mean, s_basis, s_eigen, tris = r.pca_model()
    if s_mean.size == 0 or s_mean.size % 3:
        raise ModelFileError(f"{path}: shape mean has {s_mean.size} values")
    n = s_mean.size // 3
    id_basis = _basis(s_mean, s_basis, s_eigen, path, "shape")
    c_mean, c_basis, c_eigen, _ = r.pca_model()
    n_uv = r.count()  # per-vertex texture coordinates
    uv = np.frombuffer(r.take(16 * n_uv), dtype="<f8").reshape(n_uv, 2) if n_uv else None
    exp_names, exp_basis, exp_kind = [], None, "pca"
    if version >= 2 and r.pos < len(r.data) and r.scalar("?"):
        kind = r.scalar("i")
        if kind == 0:
            e_mean, e_basis, e_eigen, _ = r.pca_model()
            exp_basis = _basis(e_mean if e_mean.size else s_mean, e_basis, e_eigen, path,
                               "expression")
            exp_names = [f"pca{i:02d}" for i in range(len(exp_basis))]
        elif kind == 1:
            exp_names, exp_basis, exp_kind = [], [], "blendshape"
            for _ in range(r.count()):
                exp_names.append(r.string())
                exp_basis.append(r.matrix().reshape(n, 3))
            exp_basis = np.stack(exp_basis) if exp_basis else None
        else:
            raise ModelFileError(f"{path}: unknown expression model variant {kind}")
    if blendshapes is not None:
        exp_names, exp_basis = read_blendshapes(blendshapes, n)
        exp_kind = "blendshape"
    albedo_mean = albedo_basis = None
    albedo_source = ""
    if c_mean.size == 3 * n:
        albedo_mean = c_mean.reshape(n, 3)
        albedo_basis = _basis(c_mean, c_basis, c_eigen, path, "colour")
        albedo_source = "Surrey colour model (as stored)"
    lm = None if landmarks is None else read_landmark_indices(landmarks, n, tris)
    uv_ok = uv is not None and len(uv) == n
    return assemble("Surrey Face Model", s_mean.reshape(n, 3), tris, id_basis, exp_basis,
                    landmarks=lm, albedo_mean=albedo_mean, albedo_basis=albedo_basis,
                    exp_names=exp_names, expression_kind=exp_kind, units=units,
                    source=f"SFM (eos v{version}): {path}",
                    license=LICENSE, uv=uv if uv_ok else None,
                    uv_triangles=tris if uv_ok else None, albedo_source=albedo_source)
