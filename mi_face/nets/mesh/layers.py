"""Graph convolutions and mesh pooling on a fixed topology, for (B, N, F) vertex features.

- `ChebConv`: Defferrard et al.'s spectral filter as a Chebyshev polynomial of order K-1 of
  the scaled normalised Laplacian L~ = 2 L / lambda_max - I with lambda_max = 2, i.e.
  L~ = -D^-1/2 A D^-1/2 (as CoMA and torch_geometric's ChebConv);
  y = sum_k T_k(L~) x Theta_k + b with T_0 = x, T_1 = L~ x, T_k = 2 L~ T_(k-1) - T_(k-2).
- `FeaStConv`: FeaStNet's feature-steered filter (Verma et al. 2018; 001 eq. 1),
  y_i = b + sum_m 1/|N_i| sum_(j in N_i) q_m(x_i, x_j) W_m x_j with
  q_m = softmax_m(u_m^T (x_j - x_i) + c_m), over the one-ring with a self loop.
- `Pool`: multiplication by a sampling matrix (down or up) of `sampling.MeshHierarchy`.

All sparse products act on the vertex axis with the batch folded into the columns, so one
sparse-dense product serves the whole batch.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import torch


def to_torch_sparse(M: sp.spmatrix, dtype=torch.float64) -> torch.Tensor:
    """Kept in double; layers cast to their input's type (exact for gradient checks)."""
    M = M.tocoo()
    idx = torch.from_numpy(np.vstack([M.row, M.col]).astype(np.int64))
    return torch.sparse_coo_tensor(idx, torch.from_numpy(M.data).to(dtype), M.shape,
                                   check_invariants=False).coalesce()


def vertex_product(S: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
    """(S @ x_b) for every b: S (N_out, N_in) sparse, x (B, N_in, F) -> (B, N_out, F)."""
    B, N, F = x.shape
    y = torch.sparse.mm(S, x.permute(1, 0, 2).reshape(N, B * F))
    return y.reshape(S.shape[0], B, F).permute(1, 0, 2)


def scaled_laplacian(A: sp.csr_matrix) -> sp.csr_matrix:
    """L~ = -D^-1/2 A D^-1/2 (the normalised Laplacian rescaled with lambda_max = 2)."""
    d = np.asarray(A.sum(1)).ravel()
    s = np.where(d > 0, 1.0 / np.sqrt(np.maximum(d, 1e-30)), 0.0)
    return -(sp.diags(s) @ A @ sp.diags(s)).tocsr()


class ChebConv(torch.nn.Module):
    def __init__(self, laplacian: sp.spmatrix, c_in: int, c_out: int, K: int = 6):
        super().__init__()
        if K < 1:
            raise ValueError(f"Chebyshev order K must be >= 1, got {K}")
        self.K = K
        self.register_buffer("L", to_torch_sparse(laplacian), persistent=False)
        self.weight = torch.nn.Parameter(torch.empty(K * c_in, c_out))
        self.bias = torch.nn.Parameter(torch.zeros(c_out))
        torch.nn.init.normal_(self.weight, 0.0, math.sqrt(1.0 / (K * c_in)))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        L = self.L.to(x.dtype)
        T = [x]
        if self.K > 1:
            T.append(vertex_product(L, x))
        for _ in range(2, self.K):
            T.append(2 * vertex_product(L, T[-1]) - T[-2])
        return torch.cat(T, -1) @ self.weight.to(x.dtype) + self.bias.to(x.dtype)


class FeaStConv(torch.nn.Module):
    def __init__(self, adjacency: sp.spmatrix, c_in: int, c_out: int, M: int = 16):
        super().__init__()
        A = sp.csr_matrix(adjacency) + sp.eye(adjacency.shape[0])   # one-ring + self loop
        A = A.tocsr()
        deg = np.diff(A.indptr)
        # Padded neighbour lists (N, D); padding points at the vertex itself and is masked.
        D = int(deg.max())
        nbr = np.repeat(np.arange(A.shape[0])[:, None], D, 1)
        mask = np.zeros((A.shape[0], D), np.float32)
        for i in range(A.shape[0]):
            cols = A.indices[A.indptr[i]:A.indptr[i + 1]]
            nbr[i, : len(cols)], mask[i, : len(cols)] = cols, 1.0
        self.register_buffer("nbr", torch.from_numpy(nbr.astype(np.int64)), persistent=False)
        self.register_buffer("mask", torch.from_numpy(mask)[:, :, None, None], persistent=False)
        inv_deg = torch.from_numpy(1.0 / deg.astype(np.float32))
        self.register_buffer("inv_deg", inv_deg[:, None, None], persistent=False)
        self.M, self.c_in, self.c_out = M, c_in, c_out
        self.weight = torch.nn.Parameter(torch.empty(M, c_in, c_out))
        self.u = torch.nn.Parameter(torch.empty(c_in, M))
        self.c = torch.nn.Parameter(torch.zeros(M))
        self.bias = torch.nn.Parameter(torch.zeros(c_out))
        torch.nn.init.normal_(self.weight, 0.0, math.sqrt(1.0 / c_in))
        torch.nn.init.normal_(self.u, 0.0, 0.1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # Vertex-major (N, B, F): gathers move whole rows of B * F values.
        xt = x.transpose(0, 1)
        xu = xt @ self.u                                                 # u_m^T x per vertex
        q = torch.softmax(xu[self.nbr] - xu[:, None] + self.c, -1)       # (N, D, B, M)
        q = q * self.mask.to(x.dtype)
        # a_i,m = sum_j q_m(i, j) x_j as one small product per (vertex, mesh), contracting the
        # neighbours: no per-edge (M x F) tensor is ever formed.
        a = q.permute(0, 2, 3, 1) @ xt[self.nbr].permute(0, 2, 1, 3)     # (N, B, M, c_in)
        y = a.flatten(-2) @ self.weight.reshape(-1, self.c_out).to(x.dtype)
        y = y * self.inv_deg.to(x.dtype) + self.bias.to(x.dtype)
        return y.transpose(0, 1)


class Pool(torch.nn.Module):
    """x -> S x on the vertex axis (a down-sampling selection or an up-sampling matrix)."""

    def __init__(self, S: sp.spmatrix):
        super().__init__()
        self.register_buffer("S", to_torch_sparse(S), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return vertex_product(self.S.to(x.dtype), x)
