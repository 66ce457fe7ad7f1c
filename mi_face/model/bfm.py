"""Basel Face Model importers: BFM 2009 (`01_MorphableModel.mat`) and BFM 2017/2019 (`.h5`).

The files are licensed by the University of Basel and cannot be redistributed; users download
them after registering. Neither ships iBUG landmarks: pass a landmark index file (see
`mi_face.model.landmark_files`), otherwise the model has none and fitting to landmarks is off.

BFM 2009: shapeMU (3N, 1) micrometres, shapePC (3N, K) orthonormal, shapeEV (K, 1) standard
deviations, texMU/texPC/texEV on a 0..255 scale, tl (F, 3) 1-based triangles; no expressions.
BFM 2017/2019: groups shape/, color/, expression/ with model/mean, model/pcaBasis,
model/pcaVariance (variances) and representer/points, representer/cells.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import ModelFileError
from .assemble import assemble
from .face_model import FaceModel
from .landmark_files import read_landmark_indices

LICENSE = "Basel Face Model, University of Basel; licensed for non-commercial research only"


def _landmarks(path, n, F):
    return None if path is None else read_landmark_indices(path, n, F)


def _scaled_basis(pc: np.ndarray, std: np.ndarray, n: int, what: str, path) -> np.ndarray:
    """(K, N, 3) sigma-scaled basis from a (3N, K) PCA basis and per-mode std."""
    pc = np.asarray(pc, dtype=np.float64)
    std = np.asarray(std, dtype=np.float64).ravel()
    if pc.ndim != 2 or pc.shape[0] != 3 * n or pc.shape[1] != std.size:
        raise ModelFileError(f"{path}: {what} basis {pc.shape} does not match {n} vertices and "
                             f"{std.size} modes")
    if np.any(std < 0) or not np.all(np.isfinite(std)):
        raise ModelFileError(f"{path}: {what} standard deviations must be finite and >= 0")
    norms = np.linalg.norm(pc, axis=0)
    # Orthonormal columns get scaled by their std; columns already scaled are kept.
    if np.allclose(norms, 1.0, rtol=1e-2):
        pc = pc * std[None, :]
    return pc.T.reshape(-1, n, 3)


def _linearised(mean: np.ndarray, basis: np.ndarray):
    """BFM colours are display-referred (sRGB-encoded): linearise around the mean.

    The encoded model c = mu + E beta becomes linear(mu) + J E beta with J the per-value slope
    of the sRGB decoding at mu, the first-order model that keeps albedo linear in beta.
    """
    from ..data.color import srgb_to_linear

    mu = np.clip(mean, 0.0, 1.0)
    slope = np.where(mu > 0.04045, 2.4 / 1.055 * ((mu + 0.055) / 1.055) ** 1.4, 1 / 12.92)
    return srgb_to_linear(mu), basis * slope[None]


def load_bfm2009(path, landmarks=None, units: str | None = None) -> FaceModel:
    import scipy.io

    path = Path(path)
    try:
        mat = scipy.io.loadmat(str(path))
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file") from None
    except Exception as e:  # noqa: BLE001 - scipy raises ValueError/TypeError/MatReadError
        raise ModelFileError(f"{path}: not a readable MATLAB file ({e})") from None
    need = ("shapeMU", "shapePC", "shapeEV", "texMU", "texPC", "texEV", "tl")
    missing = [k for k in need if k not in mat]
    if missing:
        raise ModelFileError(f"{path}: not a BFM 2009 model (missing {', '.join(missing)})")
    mu = np.asarray(mat["shapeMU"], dtype=np.float64).ravel()
    if mu.size % 3:
        raise ModelFileError(f"{path}: shapeMU length {mu.size} is not a multiple of 3")
    n = mu.size // 3
    F = np.asarray(mat["tl"], dtype=np.int64) - 1
    id_basis = _scaled_basis(mat["shapePC"], mat["shapeEV"], n, "shape", path)
    tex_mu = np.asarray(mat["texMU"], dtype=np.float64).ravel() / 255.0
    tex_basis = _scaled_basis(mat["texPC"], mat["texEV"], n, "texture", path) / 255.0
    if tex_mu.size != 3 * n:
        raise ModelFileError(f"{path}: texMU has {tex_mu.size} values, expected {3 * n}")
    lin_mu, tex_basis = _linearised(tex_mu.reshape(n, 3), tex_basis)
    return assemble("BFM 2009", mu.reshape(n, 3), F, id_basis, None,
                    landmarks=_landmarks(landmarks, n, F), albedo_mean=lin_mu,
                    albedo_basis=tex_basis, units=units, source=f"BFM 2009: {path}",
                    license=LICENSE, albedo_source="BFM 2009 texture model (linearised sRGB)")


def _h5_pca(f, group: str, n: int | None, path):
    try:
        g = f[group]
        mean = np.asarray(g["model/mean"], dtype=np.float64).ravel()
        basis = np.asarray(g["model/pcaBasis"], dtype=np.float64)
        var = np.asarray(g["model/pcaVariance"], dtype=np.float64).ravel()
    except KeyError as e:
        raise ModelFileError(f"{path}: group {group}/ lacks {e}") from None
    n = n or mean.size // 3
    if mean.size != 3 * n:
        raise ModelFileError(f"{path}: {group}/model/mean has {mean.size} values, expected {3 * n}")
    if basis.shape == (var.size, 3 * n):
        basis = basis.T
    if np.any(var < 0):
        raise ModelFileError(f"{path}: {group}/model/pcaVariance holds negative variances")
    return mean.reshape(n, 3), _scaled_basis(basis, np.sqrt(var), n, group, path)


def load_bfm2017(path, landmarks=None, units: str | None = None) -> FaceModel:
    import h5py

    path = Path(path)
    try:
        f = h5py.File(path, "r")
    except FileNotFoundError:
        raise ModelFileError(f"{path}: no such file") from None
    except OSError as e:
        raise ModelFileError(f"{path}: not a readable HDF5 file ({e})") from None
    with f:
        for g in ("shape", "color"):
            if g not in f:
                raise ModelFileError(f"{path}: not a BFM 2017/2019 model (no {g}/ group)")
        mean, id_basis = _h5_pca(f, "shape", None, path)
        n = len(mean)
        try:
            cells = np.asarray(f["shape/representer/cells"], dtype=np.int64)
        except KeyError:
            raise ModelFileError(f"{path}: shape/representer/cells (triangles) missing") from None
        F = cells.T if cells.shape[0] == 3 and cells.shape[1] != 3 else cells
        color_mean, color_basis = _linearised(*_h5_pca(f, "color", n, path))
        exp_basis = None
        if "expression" in f:
            _, exp_basis = _h5_pca(f, "expression", n, path)
    return assemble("BFM 2017/2019", mean, F, id_basis, exp_basis,
                    landmarks=_landmarks(landmarks, n, F), albedo_mean=color_mean,
                    albedo_basis=color_basis, units=units, source=f"BFM 2017/2019: {path}",
                    license=LICENSE, albedo_source="BFM color model (linearised sRGB)")
