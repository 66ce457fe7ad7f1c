"""A face model's arrays in Dr.Jit, built once per model and shared by the integrators.

Bases are tensors laid out for one GEMM per batch: the stacked identity and expression basis
``shape_basis`` (K_id + K_exp, 3N) and ``albedo_basis`` (K_alb, 3N), so that
V = X @ shape_basis + shape_mean for a batch of coefficient rows X (B, K). Dr.Jit's tensor matmul
is a tiled GEMM on the CPU and differentiable in both operands, so the same object serves
fitting (gradients to X) and model learning (gradients to the bases, see `requires_grad`).

Normals use a padded vertex->face incidence table (N, max valence) so that the forward pass only
gathers; its adjoint is a scatter into per-face normals with little contention.
"""

from __future__ import annotations

import numpy as np

from ..backend import dr, mi


def vertex_face_incidence(triangles: np.ndarray, n_vertices: int) -> np.ndarray:
    """(N, D) incident face ids per vertex, padded with -1 (D = max valence)."""
    F = np.asarray(triangles, dtype=np.int64)
    v = F.ravel()
    f = np.repeat(np.arange(len(F)), 3)
    order = np.argsort(v, kind="stable")
    v, f = v[order], f[order]
    counts = np.bincount(v, minlength=n_vertices)
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    slot = np.arange(len(v)) - start[v]
    table = np.full((n_vertices, max(1, counts.max())), -1, dtype=np.int64)
    table[v, slot] = f
    return table


class DeviceModel:
    """Dr.Jit tensors of a `FaceModel` (see the module docstring)."""

    def __init__(self, model, requires_grad: bool = False):
        self.model = model
        self.n_vertices = n = model.n_vertices
        self.layout = model.layout()
        self.n_id, self.n_exp, self.n_alb = model.n_id, model.n_exp, model.n_alb
        shape = np.concatenate([model.id_basis, model.exp_basis]).reshape(-1, 3 * n)
        self.shape_basis = mi.TensorXf(np.ascontiguousarray(shape, dtype=np.float32))
        self.shape_mean = mi.TensorXf(model.mean_shape.reshape(1, 3 * n).astype(np.float32))
        self.albedo_basis = mi.TensorXf(np.ascontiguousarray(
            model.albedo_basis.reshape(-1, 3 * n), dtype=np.float32))
        self.albedo_mean = mi.TensorXf(model.albedo_mean.reshape(1, 3 * n).astype(np.float32))
        self.triangles_np = np.asarray(model.triangles, dtype=np.int64)
        self.incidence_np = vertex_face_incidence(self.triangles_np, n)
        self.landmarks_np = np.asarray(model.landmarks, dtype=np.int64)
        if requires_grad:
            dr.enable_grad(self.shape_basis, self.shape_mean, self.albedo_basis,
                           self.albedo_mean)

    def parameters(self) -> dict:
        """The differentiable model tensors, by name (for model learning)."""
        return {"shape_basis": self.shape_basis, "shape_mean": self.shape_mean,
                "albedo_basis": self.albedo_basis, "albedo_mean": self.albedo_mean}
