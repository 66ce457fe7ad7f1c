"""FLAME importer (`generic_model.pkl` of FLAME 2020, or the same arrays in an `.npz`).

FLAME (MPI-IS, licensed, not redistributable): v_template (5023, 3) metres, f (9976, 3),
shapedirs (5023, 3, 400) with 300 identity then 100 expression directions, already scaled so
that coefficients are in standard deviations. The pickle is latin-1 and may hold `chumpy`
objects; they are read without importing chumpy (their pickled state carries the array).
The unpickler resolves only the classes such a file needs (numpy arrays and dtypes, scipy
sparse matrices, plain containers, the chumpy stub): a pickle that names anything else (e.g.
`os.system` in a crafted `__reduce__`) is refused before any of it runs.
Landmarks ship separately (e.g. a barycentric embedding); pass them as a landmark file.
FLAME has no albedo: the built-in spectral albedo model is attached.
Only the linear part is imported (no skinning/pose correctives): the jaw and neck joints stay
at rest, like the thesis's linear models.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from ..errors import ModelFileError
from .assemble import assemble
from .face_model import FaceModel
from .landmark_files import read_landmark_indices

LICENSE = "FLAME, Max Planck Institute for Intelligent Systems; licensed for research only"
N_SHAPE = 300


class _ChumpyStub:
    """Stands in for chumpy classes when unpickling; keeps the state that holds the array."""

    def __init__(self, *args, **kwargs):
        self.state = None

    def __setstate__(self, state):
        self.state = state

    def array(self) -> np.ndarray:
        s = self.state
        if isinstance(s, dict):
            for key in ("x", "a", "r"):
                if key in s and isinstance(s[key], np.ndarray | list):
                    return np.asarray(s[key])
            arrays = [v for v in s.values() if isinstance(v, np.ndarray)]
            if arrays:
                return max(arrays, key=lambda a: a.size)
        if isinstance(s, tuple | list):
            for v in s:
                if isinstance(v, np.ndarray):
                    return v
        raise ModelFileError("a chumpy object in the FLAME pickle holds no array")


# (module, name) pairs a FLAME pickle may name, in Python 2 and 3 spellings (numpy 1 and 2).
_ALLOWED = {
    *((m, n) for m in ("numpy.core.multiarray", "numpy._core.multiarray")
      for n in ("_reconstruct", "scalar")),
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
    ("_codecs", "encode"),  # how protocol 2 stores bytes
    *((f"scipy.sparse.{p}{kind}", f"{kind}_matrix") for p in ("", "_")
      for kind in ("csc", "csr", "coo")),
    ("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor"),
    ("__builtin__", "object"), ("builtins", "object"),
    ("collections", "OrderedDict"),
}


class _Unpickler(pickle.Unpickler):
    def find_class(self, module, name):
        if module.split(".")[0] == "chumpy":
            return _ChumpyStub
        if (module, name) not in _ALLOWED:
            raise ModelFileError(f"refused: the pickle names {module}.{name}, which a FLAME "
                                 "model does not hold (a pickle can run code when loaded)")
        return super().find_class(module, name)


def _as_array(v) -> np.ndarray:
    return v.array() if isinstance(v, _ChumpyStub) else np.asarray(v)


def _read(path: Path) -> dict:
    if not path.is_file():
        raise ModelFileError(f"{path}: no such file")
    if path.suffix.lower() == ".npz":
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except Exception as e:  # noqa: BLE001
            raise ModelFileError(f"{path}: corrupt or truncated npz ({e})") from None
    try:
        with open(path, "rb") as fh:
            d = _Unpickler(fh, encoding="latin1").load()
    except ModelFileError as e:
        raise ModelFileError(f"{path}: {e}") from None
    except Exception as e:  # noqa: BLE001 - pickle raises many types on bad input
        raise ModelFileError(f"{path}: not a readable FLAME pickle ({e})") from None
    if not isinstance(d, dict):
        raise ModelFileError(f"{path}: expected a dict of FLAME arrays")
    return d


def load_flame(path, landmarks=None, units: str | None = None,
               n_shape: int = N_SHAPE) -> FaceModel:
    path = Path(path)
    d = _read(path)
    missing = [k for k in ("v_template", "f", "shapedirs") if k not in d]
    if missing:
        raise ModelFileError(f"{path}: not a FLAME model (missing {', '.join(missing)})")
    V = _as_array(d["v_template"]).astype(np.float64)
    F = _as_array(d["f"]).astype(np.int64)
    dirs = _as_array(d["shapedirs"]).astype(np.float64)
    n = len(V)
    if V.shape != (n, 3) or dirs.ndim != 3 or dirs.shape[:2] != (n, 3):
        raise ModelFileError(f"{path}: shapedirs {dirs.shape} does not match v_template "
                             f"{V.shape}")
    k = dirs.shape[2]
    n_shape = min(n_shape, k)
    id_basis = np.moveaxis(dirs[:, :, :n_shape], 2, 0)
    exp_basis = np.moveaxis(dirs[:, :, n_shape:], 2, 0)
    lm = None if landmarks is None else read_landmark_indices(landmarks, n, F)
    return assemble("FLAME", V, F, id_basis, exp_basis, landmarks=lm, units=units,
                    exp_names=[f"exp{i:03d}" for i in range(exp_basis.shape[0])],
                    source=f"FLAME: {path}", license=LICENSE)
