"""A face model's arrays in Dr.Jit, built once per model and shared by the integrators.

Bases are tensors laid out for one GEMM per batch: the stacked identity and expression basis
``shape_basis`` (K_id + K_exp, 3N) and ``albedo_basis`` (K_alb, 3N), so that
V = X @ shape_basis + shape_mean for a batch of coefficient rows X (B, K). Dr.Jit's tensor matmul
is a tiled GEMM on the CPU and differentiable in both operands, so the same object serves
fitting (gradients to X) and model learning (gradients to the bases, see `requires_grad`).

Normals use a padded vertex->face incidence table (N, max valence), kept on the device with the
triangles, so that the integrator computes every index it gathers inside its kernels, and a
corner table (N, max valence, 2) holding, per incident face (v, a, b), its other two corners in
winding order: a sparse set of lanes then gathers 2 instead of 4 indices and 2 instead of 3
positions per incident face.
"""

from __future__ import annotations

import sys

import numpy as np

from ..backend import device_array, dr, mi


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


def vertex_face_corners(triangles: np.ndarray, incidence: np.ndarray) -> np.ndarray:
    """(N, D, 2): per incident face of vertex v, its corners after v in winding order (a, b),
    so that the face is (v, a, b) up to a cyclic shift and its normal is (a - v) x (b - v);
    padded with -1 where `incidence` is."""
    F = np.asarray(triangles, dtype=np.int64)
    f = np.where(incidence < 0, 0, incidence)
    tri = F[f]  # (N, D, 3)
    v = np.arange(len(incidence))[:, None, None]
    k = np.argmax(tri == v, axis=2)  # the position of v in each of its faces
    a = np.take_along_axis(tri, ((k + 1) % 3)[..., None], 2)[..., 0]
    b = np.take_along_axis(tri, ((k + 2) % 3)[..., None], 2)[..., 0]
    out = np.stack([a, b], -1)
    out[incidence < 0] = -1
    return out


NO_FACE = 0xFFFFFFFF  # padding of the device-side incidence and corner tables


def host_view(a):
    """Zero-copy view of an evaluated Dr.Jit CPU array or tensor for the basis products: a
    torch tensor when torch is loaded (model learning: its OpenMP BLAS uses every core on a
    batch and its workers sleep between calls, OMP_WAIT_POLICY=PASSIVE, see nets/threads.py),
    else a numpy array (a fit: backend.py limits numpy's BLAS to one thread, so no worker
    spins against Dr.Jit's pool, and the fit does not pay torch's 3 s import)."""
    if "torch" in sys.modules:
        import torch

        return torch.from_dlpack(a)
    return np.from_dlpack(a)


def device_tensor(y) -> mi.TensorXf:
    """A product back in Dr.Jit: torch's buffers are shared (64-byte aligned), numpy's copied
    to an aligned buffer (`backend.device_array`)."""
    if isinstance(y, np.ndarray):
        return device_array(mi.TensorXf, y)
    return mi.TensorXf(y.contiguous())


class _BasisProduct(dr.CustomOp):
    """Y = x[:, start:start + K] @ E + A for a code batch x (B, size), with BLAS on the CPU.

    Dr.Jit's tiled `dr.matmul` launched about 35 GEMM kernels per product for a (1, 144) x
    (144, 28k) matrix-vector product, 10x slower than one sgemv. On the LLVM backend the arrays
    are shared zero-copy (DLPack) with torch or numpy (`host_view`).
    x is taken whole and sliced here, and the gradient goes back to x as one dense block:
    Dr.Jit lost adjoints of gathers out of tensor slices on more than one thread.
    """

    def eval(self, x, E, A, start, basis_grad):
        self.start, self.k, self.basis_grad = start, E.shape[0], basis_grad
        self.x, self.E = x, E
        X = host_view(x)[:, start:start + self.k]
        return device_tensor(host_view(A) + X @ host_view(E))

    def forward(self):
        dX = host_view(self.grad_in("x"))[:, self.start:self.start + self.k]
        out = dX @ host_view(self.E)
        if self.basis_grad:
            X = host_view(self.x)[:, self.start:self.start + self.k]
            out = out + host_view(self.grad_in("A")) + X @ host_view(self.grad_in("E"))
        self.set_grad_out(device_tensor(out))

    def backward(self):
        G = host_view(self.grad_out())
        x = host_view(self.x)
        gx = x * 0  # zeros of x's shape and type, in x's library
        gx[:, self.start:self.start + self.k] = G @ host_view(self.E).T
        self.set_grad_in("x", device_tensor(gx))
        if self.basis_grad:
            X = x[:, self.start:self.start + self.k]
            self.set_grad_in("E", device_tensor(X.T @ G))
            self.set_grad_in("A", device_tensor(G.sum(0)[None]))

    def name(self):
        return "BasisProduct"


def basis_product(x: mi.TensorXf, start: int, E: mi.TensorXf, A: mi.TensorXf) -> mi.TensorXf:
    """(B, 3N) = x[:, start:start + K] @ E + A, differentiable in x, E and A."""
    if dr.backend_v(x) == dr.JitBackend.LLVM:
        return dr.custom(_BasisProduct, x, E, A, start, dr.grad_enabled(E, A))
    X = x[:, start:start + E.shape[0]]
    return dr.matmul(X, E) + A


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
        self.max_valence = self.incidence_np.shape[1]
        self.incidence = mi.UInt32(np.where(self.incidence_np < 0, NO_FACE,
                                            self.incidence_np).astype(np.uint32).ravel())
        self.triangles = mi.UInt32(self.triangles_np.astype(np.uint32).ravel())
        self.corners_np = vertex_face_corners(self.triangles_np, self.incidence_np)
        self.corners = mi.UInt32(np.where(self.corners_np < 0, NO_FACE, self.corners_np)
                                 .astype(np.uint32).ravel())
        if requires_grad:
            dr.enable_grad(self.shape_basis, self.shape_mean, self.albedo_basis,
                           self.albedo_mean)

    def parameters(self) -> dict:
        """The differentiable model tensors, by name (for model learning)."""
        return {"shape_basis": self.shape_basis, "shape_mean": self.shape_mean,
                "albedo_basis": self.albedo_basis, "albedo_mean": self.albedo_mean}
