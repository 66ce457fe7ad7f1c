"""`FaceModel`: a linear 3D morphable face model (thesis eq. 2.1-2.2) held as numpy arrays.

Shapes (N vertices, F triangles):
    mean_shape (N, 3) mm, model frame (x right, y up, z out of the face)
    id_basis (K_id, N, 3), exp_basis (K_exp, N, 3), albedo_basis (K_alb, N, 3)
        sigma-scaled: coefficient 1 is one prior standard deviation, so E^T E = diag(sigma^2)
        in the native coefficient units. The `*_sigma` arrays keep those standard deviations
        (PCA: the per-mode standard deviation; blendshapes: the assumed std of a weight).
    albedo_mean (N, 3) linear RGB diffuse albedo in [0, 1]
    triangles (F, 3) consistent outward winding
    landmarks (68,) iBUG vertex indices, -1 where the source defines none;
    contour_candidates (17, M) per jaw landmark (-1 pads)
    regions {name: (N,) bool}; "face" is the face area, "skin" the reflectance-constancy region

A model is immutable once built; methods return new arrays or new models.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import geometry
from ..errors import ConfigError, ModelFileError
from ..fileio import atomic_path

FORMAT_VERSION = 1
N_LANDMARKS = 68
N_CONTOUR = 17  # iBUG jaw line, landmarks 0..16


@dataclass(frozen=True, eq=False)
class FaceModel:
    name: str
    mean_shape: np.ndarray
    id_basis: np.ndarray
    exp_basis: np.ndarray
    albedo_mean: np.ndarray
    albedo_basis: np.ndarray
    triangles: np.ndarray
    landmarks: np.ndarray
    id_sigma: np.ndarray
    exp_sigma: np.ndarray
    albedo_sigma: np.ndarray
    exp_names: tuple[str, ...] = ()
    expression_kind: str = "pca"  # "pca" (signed Gaussian modes) or "blendshape" (weights >= 0)
    contour_candidates: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int64))
    regions: dict[str, np.ndarray] = field(default_factory=dict)
    uv: np.ndarray | None = None
    uv_triangles: np.ndarray | None = None
    source: str = ""
    source_units: str = "mm"
    license: str = ""
    albedo_source: str = ""

    def __post_init__(self):
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
        i64 = lambda a: np.ascontiguousarray(a, dtype=np.int64)  # noqa: E731
        for name in ("mean_shape", "id_basis", "exp_basis", "albedo_mean", "albedo_basis",
                     "id_sigma", "exp_sigma", "albedo_sigma"):
            object.__setattr__(self, name, f32(getattr(self, name)))
        for name in ("triangles", "landmarks", "contour_candidates"):
            object.__setattr__(self, name, i64(getattr(self, name)))
        object.__setattr__(self, "regions", {k: np.asarray(v, dtype=bool)
                                             for k, v in self.regions.items()})
        object.__setattr__(self, "exp_names", tuple(str(s) for s in self.exp_names))
        self._check()
        for a in self._arrays().values():
            if isinstance(a, np.ndarray):
                a.setflags(write=False)

    # -- consistency ----------------------------------------------------------------------
    def _check(self) -> None:
        n = self.mean_shape.shape[0]

        def need(cond: bool, what: str) -> None:
            if not cond:
                raise ModelFileError(f"model {self.name!r}: {what}")

        need(self.mean_shape.shape == (n, 3) and n >= 3, f"mean_shape must be (N, 3), got "
             f"{self.mean_shape.shape}")
        for b, s in (("id_basis", "id_sigma"), ("exp_basis", "exp_sigma"),
                     ("albedo_basis", "albedo_sigma")):
            basis, sigma = getattr(self, b), getattr(self, s)
            need(basis.ndim == 3 and basis.shape[1:] == (n, 3),
                 f"{b} must be (K, {n}, 3), got {basis.shape}")
            need(sigma.shape == (basis.shape[0],), f"{s} must have {basis.shape[0]} values, "
                 f"got {sigma.shape}")
        need(self.albedo_mean.shape == (n, 3), f"albedo_mean must be ({n}, 3), got "
             f"{self.albedo_mean.shape}")
        for name, a in self._arrays().items():
            if isinstance(a, np.ndarray) and a.dtype.kind == "f":
                need(bool(np.all(np.isfinite(a))), f"{name} holds NaN or inf")
        t = self.triangles
        need(t.ndim == 2 and t.shape[1] == 3 and len(t) > 0, f"triangles must be (F, 3), got "
             f"{t.shape}")
        need(t.min() >= 0 and t.max() < n, f"triangle indices must lie in [0, {n})")
        need(self.landmarks.shape == (N_LANDMARKS,), f"landmarks must be {N_LANDMARKS} vertex "
             f"indices, got {self.landmarks.shape}")
        need(self.landmarks.min() >= -1 and self.landmarks.max() < n, "landmark vertex index "
             "out of range (-1 marks a landmark the model does not define)")
        c = self.contour_candidates
        need(c.size == 0 or (c.ndim == 2 and c.shape[0] == N_CONTOUR and c.max() < n
                             and c.min() >= -1), f"contour_candidates must be ({N_CONTOUR}, M) "
             "vertex indices padded with -1")
        for k, m in self.regions.items():
            need(m.shape == (n,), f"region {k!r} must be a ({n},) mask, got {m.shape}")
        need(len(self.exp_names) in (0, self.exp_basis.shape[0]), "exp_names must name every "
             "expression mode")
        need(self.expression_kind in ("pca", "blendshape"), "expression_kind must be 'pca' or "
             f"'blendshape', got {self.expression_kind!r}")
        if self.uv is not None:
            need(self.uv_triangles is not None and np.shape(self.uv_triangles) == t.shape,
                 "uv_triangles must match triangles")

    def _arrays(self) -> dict[str, np.ndarray | None]:
        return {k: getattr(self, k) for k in (
            "mean_shape", "id_basis", "exp_basis", "albedo_mean", "albedo_basis", "triangles",
            "landmarks", "id_sigma", "exp_sigma", "albedo_sigma", "contour_candidates", "uv",
            "uv_triangles")}

    @classmethod
    def rigid(cls, name: str, vertices: np.ndarray, triangles: np.ndarray,
              albedo: np.ndarray | None = None) -> FaceModel:
        """A model without modes: one fixed mesh (mm, +z towards the viewer) with per-vertex
        albedo (default 0.5 grey), so any mesh renders through the integrators."""
        V = np.asarray(vertices, dtype=np.float32)
        n = len(V)
        rho = np.full((n, 3), 0.5) if albedo is None else np.broadcast_to(albedo, (n, 3))
        empty = np.zeros((0, n, 3))
        return cls(name=name, mean_shape=V, id_basis=empty, exp_basis=empty,
                   albedo_mean=rho, albedo_basis=empty, triangles=triangles,
                   landmarks=np.full(N_LANDMARKS, -1), id_sigma=np.zeros(0),
                   exp_sigma=np.zeros(0), albedo_sigma=np.zeros(0), source="rigid mesh")

    # -- sizes ------------------------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return self.mean_shape.shape[0]

    @property
    def landmarks_defined(self) -> np.ndarray:
        """(68,) bool: which iBUG landmarks this model has a vertex for."""
        return self.landmarks >= 0

    # -- regions ----------------------------------------------------------------------------
    @property
    def face_mask(self) -> np.ndarray:
        """(N,) bool: the face area, where fitting samples and errors are measured (every
        vertex for a model that defines no "face" region)."""
        face = self.regions.get("face")
        return np.ones(self.n_vertices, bool) if face is None else face

    @property
    def face_vertices(self) -> np.ndarray:
        """Indices of the face area's vertices (see `face_mask`)."""
        return np.flatnonzero(self.face_mask)

    @property
    def n_id(self) -> int:
        return self.id_basis.shape[0]

    @property
    def n_exp(self) -> int:
        return self.exp_basis.shape[0]

    @property
    def n_alb(self) -> int:
        return self.albedo_basis.shape[0]

    def layout(self):
        """The code layout for all of this model's modes (see `mi_face.code`)."""
        from ..code import CodeLayout

        return CodeLayout(self.n_id, self.n_exp, self.n_alb)

    # -- evaluation (eq. 2.1, 2.2) -----------------------------------------------------------
    def shape(self, alpha=None, delta=None) -> np.ndarray:
        """V = A_s + E_id alpha + E_exp delta, (N, 3) mm; None means all-zero coefficients."""
        V = self.mean_shape.astype(np.float64)
        if alpha is not None:
            V = V + np.tensordot(self._coeffs(alpha, self.n_id, "alpha"), self.id_basis, 1)
        if delta is not None:
            V = V + np.tensordot(self._coeffs(delta, self.n_exp, "delta"), self.exp_basis, 1)
        return V

    def albedo(self, beta=None) -> np.ndarray:
        """R = A_r + E_r beta, (N, 3) linear RGB (not clipped)."""
        R = self.albedo_mean.astype(np.float64)
        if beta is not None:
            R = R + np.tensordot(self._coeffs(beta, self.n_alb, "beta"), self.albedo_basis, 1)
        return R

    @staticmethod
    def _coeffs(c, k: int, name: str) -> np.ndarray:
        c = np.asarray(c, dtype=np.float64)
        if c.shape != (k,):
            raise ValueError(f"{name} must have {k} values, got shape {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"{name} holds NaN or inf")
        return c

    def vertex_normals(self, V: np.ndarray | None = None) -> np.ndarray:
        """Area-weighted one-ring normals of V (default: the mean shape)."""
        return geometry.vertex_normals(self.mean_shape if V is None else V, self.triangles)

    def sample(self, rng: np.random.Generator | int | None = None, scale: float = 1.0,
               expression_scale: float | None = None):
        """(alpha, delta, beta) drawn from the prior of each part.

        Identity and albedo: N(0, scale^2). Expression: N(0, expression_scale^2) for PCA
        modes; for blendshapes, whose weights are one-sided, max(0, N(0, expression_scale^2))
        clipped to 1, so about half of them are inactive, as in real expressions.
        """
        rng = np.random.default_rng(rng)
        es = scale if expression_scale is None else expression_scale
        delta = es * rng.standard_normal(self.n_exp)
        if self.expression_kind == "blendshape":
            delta = np.clip(delta, 0.0, 1.0)
        return (scale * rng.standard_normal(self.n_id), delta,
                scale * rng.standard_normal(self.n_alb))

    # -- derived models ----------------------------------------------------------------------
    def truncated(self, n_id: int | None = None, n_exp: int | None = None,
                  n_alb: int | None = None) -> FaceModel:
        """Keep the first modes of each basis (e.g. 80/64/80 for MoFA's 257-value code)."""
        n_id = self.n_id if n_id is None else min(n_id, self.n_id)
        n_exp = self.n_exp if n_exp is None else min(n_exp, self.n_exp)
        n_alb = self.n_alb if n_alb is None else min(n_alb, self.n_alb)
        return replace(self, id_basis=self.id_basis[:n_id], id_sigma=self.id_sigma[:n_id],
                       exp_basis=self.exp_basis[:n_exp], exp_sigma=self.exp_sigma[:n_exp],
                       exp_names=self.exp_names[:n_exp] if self.exp_names else (),
                       albedo_basis=self.albedo_basis[:n_alb],
                       albedo_sigma=self.albedo_sigma[:n_alb])

    def restricted(self, vertices, name: str | None = None) -> FaceModel:
        """The model on a vertex subset (indices or a bool mask), triangles re-indexed.

        Triangles with any corner outside the subset are dropped; every landmark and contour
        candidate must stay inside (contour candidates outside are dropped from their row).
        """
        keep = np.zeros(self.n_vertices, dtype=bool)
        vertices = np.asarray(vertices)
        keep[vertices if vertices.dtype != bool else np.flatnonzero(vertices)] = True
        new_index = np.full(self.n_vertices, -1, dtype=np.int64)
        new_index[keep] = np.arange(keep.sum())
        lost = (self.landmarks >= 0) & ~keep[np.maximum(self.landmarks, 0)]
        if lost.any():
            raise ValueError(f"landmarks {np.flatnonzero(lost).tolist()} lie outside the subset")
        tri = self.triangles[keep[self.triangles].all(axis=1)]
        if len(tri) == 0:
            raise ValueError("the vertex subset contains no whole triangle")
        cc = self.contour_candidates
        if cc.size:
            rows = [new_index[r[(r >= 0)]] for r in cc]
            rows = [r[r >= 0] for r in rows]
            width = max(1, max(len(r) for r in rows))
            cc = np.full((len(rows), width), -1, dtype=np.int64)
            for i, r in enumerate(rows):
                cc[i, : len(r)] = r
        uv, uv_tri = self.uv, self.uv_triangles
        if uv is not None:
            uv_tri = uv_tri[keep[self.triangles].all(axis=1)]
        return replace(
            self, name=name or f"{self.name}[{int(keep.sum())}]",
            mean_shape=self.mean_shape[keep], id_basis=self.id_basis[:, keep],
            exp_basis=self.exp_basis[:, keep], albedo_mean=self.albedo_mean[keep],
            albedo_basis=self.albedo_basis[:, keep], triangles=new_index[tri],
            landmarks=np.where(self.landmarks >= 0, new_index[np.maximum(self.landmarks, 0)], -1),
            contour_candidates=cc,
            regions={k: v[keep] for k, v in self.regions.items()}, uv=uv, uv_triangles=uv_tri)

    def with_albedo(self, albedo_mean, albedo_basis, albedo_sigma, source: str) -> FaceModel:
        return replace(self, albedo_mean=albedo_mean, albedo_basis=albedo_basis,
                       albedo_sigma=albedo_sigma, albedo_source=source)

    # -- export -----------------------------------------------------------------------------
    def to_trimesh(self, V: np.ndarray | None = None, colors: np.ndarray | None = None):
        """A trimesh.Trimesh of V (default mean shape) with linear-RGB `colors` as sRGB bytes."""
        import trimesh

        from ..data.color import linear_to_srgb8

        V = self.mean_shape if V is None else V
        colors = self.albedo_mean if colors is None else colors
        return trimesh.Trimesh(vertices=np.asarray(V, dtype=np.float64), faces=self.triangles,
                               vertex_colors=linear_to_srgb8(colors), process=False)

    def export_mesh(self, path: str | os.PathLike, V=None, colors=None) -> None:
        """Write PLY or OBJ (by extension) with per-vertex colours, atomically."""
        from ..data.color import linear_to_srgb8
        from .mesh_files import write_obj, write_ply

        suffix = Path(path).suffix.lower()
        if suffix not in (".ply", ".obj"):
            raise ConfigError(f"{path}: mesh export writes .ply or .obj, not {suffix!r}")
        V = self.mean_shape if V is None else V
        colors = self.albedo_mean if colors is None else colors
        write = write_ply if suffix == ".ply" else write_obj
        write(path, V, self.triangles, linear_to_srgb8(colors))

    # -- own file format ---------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> None:
        """Versioned `.npz` (arrays) with a JSON header (names, metadata)."""
        meta = {"format": "mi_face.FaceModel", "version": FORMAT_VERSION, "name": self.name,
                "exp_names": list(self.exp_names), "expression_kind": self.expression_kind,
                "regions": sorted(self.regions),
                "source": self.source, "source_units": self.source_units,
                "license": self.license, "albedo_source": self.albedo_source}
        arrays = {k: v for k, v in self._arrays().items() if v is not None}
        arrays.update({f"region_{k}": v for k, v in self.regions.items()})
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez_compressed(f, __meta__=np.array(json.dumps(meta)), **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> FaceModel:
        path = Path(path)
        if not path.is_file():
            raise ModelFileError(f"{path}: no such model file")
        with open(path, "rb") as fh:
            if fh.read(4) != b"PK\x03\x04":  # an .npz is a zip archive
                raise ModelFileError(f"{path}: not an mi_face model (.npz) file")
        try:
            with np.load(path, allow_pickle=False) as z:
                if "__meta__" not in z.files:
                    raise ModelFileError(f"{path}: not an mi_face model (no header); to read a "
                                         "model of another format use `mi-face model import`")
                meta = json.loads(str(z["__meta__"]))
                if meta.get("format") != "mi_face.FaceModel":
                    raise ModelFileError(f"{path}: not an mi_face model file")
                if meta.get("version", 0) > FORMAT_VERSION:
                    raise ModelFileError(f"{path}: format version {meta['version']} is newer "
                                         f"than this mi_face ({FORMAT_VERSION}); upgrade mi_face")
                arrays = {k: z[k] for k in z.files if k != "__meta__"}
        except ModelFileError:
            raise
        except Exception as e:  # zipfile/npy errors for corrupt or truncated files
            raise ModelFileError(f"{path}: corrupt or truncated model file ({e})") from None
        regions = {k: arrays.pop(f"region_{k}") for k in meta["regions"]}
        required = ("mean_shape", "id_basis", "exp_basis", "albedo_mean", "albedo_basis",
                    "triangles", "landmarks", "id_sigma", "exp_sigma", "albedo_sigma")
        missing = [k for k in required if k not in arrays]
        if missing:
            raise ModelFileError(f"{path}: missing arrays {', '.join(missing)}")
        try:
            return cls(name=meta["name"], exp_names=tuple(meta["exp_names"]), regions=regions,
                       expression_kind=meta.get("expression_kind", "pca"),
                       source=meta["source"], source_units=meta["source_units"],
                       license=meta["license"], albedo_source=meta["albedo_source"], **arrays)
        except ModelFileError as e:
            raise ModelFileError(f"{path}: {e}") from None

    def info(self) -> dict:
        """Counts, units and landmarks, as `mi-face model info --json` prints them."""
        V = self.mean_shape
        return {
            "name": self.name, "vertices": self.n_vertices, "triangles": len(self.triangles),
            "identity_modes": self.n_id, "expression_modes": self.n_exp,
            "albedo_modes": self.n_alb, "code_size": self.layout().size,
            "expression_kind": self.expression_kind,
            "units": "mm", "source_units": self.source_units,
            "extent_mm": np.round(V.max(0) - V.min(0), 2).tolist(),
            "landmarks": self.landmarks.tolist(),
            "contour_candidates": int((self.contour_candidates >= 0).sum()),
            "regions": {k: int(v.sum()) for k, v in self.regions.items()},
            "expression_names": list(self.exp_names), "has_uv": self.uv is not None,
            "source": self.source, "albedo_source": self.albedo_source, "license": self.license,
        }
