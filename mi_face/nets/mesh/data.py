"""Mesh datasets with one topology, sampled from a face model (identity x expression).

Each mesh is one identity with one named expression at one intensity (or neutral), so the
expressions are classes as in CoMA's dataset: `interpolation_split` holds out 10 % of the
meshes at random (001 Table 1), `extrapolation_split` one whole expression (001 Table 2).
The meshes live on the model's face region, optionally decimated (`sampling.decimate`, which
keeps a subset of the model's own vertices) so that the networks train on a laptop CPU; the
errors are then per-vertex distances on those vertices, in the model's millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...errors import ConfigError
from ...fileio import atomic_path
from .sampling import decimate


@dataclass(frozen=True)
class MeshDataset:
    vertices: np.ndarray        # (S, N, 3) float32, mm
    triangles: np.ndarray       # (m, 3)
    template: np.ndarray        # (N, 3) the model's mean shape on these vertices
    labels: np.ndarray          # (S,) expression class; 0 is neutral
    label_names: tuple[str, ...]
    identities: np.ndarray      # (S,) identity index
    model_vertices: np.ndarray  # (N,) indices into the source model's vertices
    source: str

    def __len__(self) -> int:
        return len(self.vertices)

    @property
    def n_vertices(self) -> int:
        return self.vertices.shape[1]

    def save(self, path) -> None:
        with atomic_path(path) as tmp:
            with open(tmp, "wb") as f:
                np.savez(f, vertices=self.vertices, triangles=self.triangles,
                         template=self.template, labels=self.labels,
                         label_names=np.asarray(self.label_names), identities=self.identities,
                         model_vertices=self.model_vertices, source=np.asarray(self.source))

    @classmethod
    def load(cls, path) -> MeshDataset:
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: no such mesh dataset")
        try:
            with np.load(p, allow_pickle=False) as z:
                ds = cls(z["vertices"], z["triangles"], z["template"], z["labels"],
                         tuple(str(s) for s in z["label_names"]), z["identities"],
                         z["model_vertices"], str(z["source"]))
        except (KeyError, ValueError, OSError) as e:
            raise ConfigError(f"{p}: not a mesh dataset ({e})") from None
        if ds.vertices.ndim != 3 or ds.vertices.shape[2] != 3 or \
                not np.isfinite(ds.vertices).all():
            raise ConfigError(f"{p}: vertices must be finite (S, N, 3)")
        return ds

    def label_index(self, name: str) -> int:
        if name not in self.label_names:
            raise ConfigError(f"no expression {name!r} in this dataset (one of "
                              f"{', '.join(self.label_names)})")
        return self.label_names.index(name)

    def interpolation_split(self, test_fraction: float = 0.1, seed: int = 0):
        """(train, test) indices, a random 9:1 split of all meshes."""
        order = np.random.default_rng(seed).permutation(len(self))
        n_test = max(1, int(round(test_fraction * len(self))))
        return np.sort(order[n_test:]), np.sort(order[:n_test])

    def extrapolation_split(self, label: str):
        """(train, test): every mesh of one expression is held out."""
        test = self.labels == self.label_index(label)
        return np.flatnonzero(~test), np.flatnonzero(test)

    def split(self, spec: str, seed: int = 0):
        """"interpolation" or "extrapolation:<expression>"."""
        if spec == "interpolation":
            return self.interpolation_split(seed=seed)
        if spec.startswith("extrapolation:"):
            return self.extrapolation_split(spec.split(":", 1)[1])
        raise ConfigError(f"unknown split {spec!r} (interpolation or extrapolation:<name>)")


def face_mesh(model, decimation: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, triangles): the model's face region (vertices in a triangle), decimated by
    `decimation` with quadric-error half-edge collapses; vertices index the model."""
    face = model.face_mask
    tri = model.triangles[face[model.triangles].all(1)]
    ids = np.unique(tri)
    index = np.full(model.n_vertices, -1, np.int64)
    index[ids] = np.arange(len(ids))
    tri = index[tri]
    if decimation > 1:
        kept, tri = decimate(model.mean_shape[ids], tri, int(np.ceil(len(ids) / decimation)))
        ids = ids[kept]
    return ids, tri


def generate(model, identities: int = 100, intensities: int = 2, identity_scale: float = 0.8,
             decimation: float = 4.0, seed: int = 0, progress=None,
             prior_expressions: float | None = None) -> MeshDataset:
    """identities x (neutral + every expression at `intensities` random strengths in
    [0.3, 1]); for a PCA expression model, random N(0, 1) expressions form one class.

    With `prior_expressions` = s, each identity instead gets `intensities` expressions drawn
    from the model's prior at scale s (`FaceModel.sample`: several blendshapes at once), one
    class "random": the distribution a shape prior for fitting must cover."""
    rng = np.random.default_rng(seed)
    ids, tri = face_mesh(model, decimation)
    mean = model.mean_shape[ids].astype(np.float64)
    E_id = model.id_basis[:, ids].astype(np.float64)       # sigma-scaled: alpha ~ N(0, 1)
    E_exp = model.exp_basis[:, ids].astype(np.float64)
    blend = model.expression_kind == "blendshape"
    names = ("neutral",) + (tuple(model.exp_names) if blend and prior_expressions is None
                            else ("random",))
    V, labels, who = [], [], []
    for i in range(identities):
        shape = mean + np.tensordot(identity_scale * rng.standard_normal(model.n_id), E_id, 1)
        V.append(shape)
        labels.append(0)
        if prior_expressions is not None:
            for _ in range(intensities):
                delta = model.sample(rng, 1.0, prior_expressions)[1]
                V.append(shape + np.tensordot(delta, E_exp, 1))
                labels.append(1)
        elif blend:
            for e in range(model.n_exp):
                for w in rng.uniform(0.3, 1.0, intensities):
                    V.append(shape + w * E_exp[e])
                    labels.append(e + 1)
        else:
            for _ in range(intensities):
                V.append(shape + np.tensordot(rng.standard_normal(model.n_exp), E_exp, 1))
                labels.append(1)
        who += [i] * (len(V) - len(who))
        if progress is not None:
            progress(i + 1, identities)
    return MeshDataset(np.asarray(V, np.float32), tri, mean.astype(np.float32),
                       np.asarray(labels, np.int64), names, np.asarray(who, np.int64),
                       ids, f"{model.name}: {identities} identities at {identity_scale} sigma, "
                       f"decimation {decimation}")
