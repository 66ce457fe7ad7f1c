"""Mesh autoencoders on one topology, all on normalised (B, N, 3) vertex positions.

- `GraphAE("cheb")`: CoMA (Ranjan et al. 2018; 000 Tables 1-2): Chebyshev convolutions with
  ReLU, down-sampling after each, a linear map to the latent code and back, a final
  convolution to xyz. Loss: L1.
- `GraphAE("feast")`: the multi-scale FeaStNet AE of 001 (Fig. 1, filters 16-32-64-96-128-256,
  batch norm + ReLU, latent 128), and with `variational=True` its VAE (001 eq. 3). Loss: the
  squared per-vertex distance (001 eq. 2) + a KL term whose weight grows linearly to its final
  value over a warm-up.
- `LocallyWeightedAE`: 000 ch. IV: a CoMA encoder, K bias-free Z x Z projections giving part
  codes z_k, the decoder input G[p] = sum_k W[p, k] z_k on the coarsest mesh with the sparse-NMF
  local weights W (`local_weights`), a per-vertex linear layer (each coarse vertex its own
  Z -> C map, so a part code reaches only the vertices its weight covers), then the CoMA
  decoder. Loss: L1 + the cycle-consistency loss of 000 ch. IV.D. Ablation variants:
  "no_weights" (W = 1/K), "no_projection" (part codes from the masked encoder features).
- `PCAModel`: the linear baseline with the same latent size (fit in closed form).

`loss(x, step)` returns (scalar, dict of floats); the training loop knows nothing else.
"""

from __future__ import annotations

import numpy as np
import torch

from ...geometry import adjacency
from .layers import ChebConv, FeaStConv, Pool, scaled_laplacian
from .sampling import MeshHierarchy


def _conv(kind: str, h: MeshHierarchy, level: int, c_in: int, c_out: int, K: int, M: int):
    A = adjacency(h.levels[level].triangles, h.sizes()[level])
    if kind == "cheb":
        return ChebConv(scaled_laplacian(A), c_in, c_out, K)
    if kind == "feast":
        return FeaStConv(A, c_in, c_out, M)
    raise ValueError(f"unknown convolution {kind!r} (cheb or feast)")


class _VertexNorm(torch.nn.Module):
    """Batch norm over every vertex of every mesh in the batch, per feature channel."""

    def __init__(self, c: int):
        super().__init__()
        self.bn = torch.nn.BatchNorm1d(c)

    def forward(self, x):
        return self.bn(x.reshape(-1, x.shape[-1])).reshape(x.shape)


class _Encoder(torch.nn.Module):
    """conv -> (norm) -> ReLU -> down, once per level; returns the coarsest features."""

    def __init__(self, h, kind, channels, batch_norm, K, M):
        super().__init__()
        if len(channels) != len(h.levels) - 1:
            raise ValueError(f"{len(channels)} encoder channels for {len(h.levels) - 1} "
                             "down-sampling levels")
        c_in, layers = 3, []
        for level, c in enumerate(channels):
            layers += [_conv(kind, h, level, c_in, c, K, M)]
            layers += [_VertexNorm(c)] if batch_norm else []
            layers += [torch.nn.ReLU(), Pool(h.levels[level + 1].down)]
            c_in = c
        self.net = torch.nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


class _Decoder(torch.nn.Module):
    """up -> conv -> (norm) -> ReLU per level from the coarsest; the last conv gives xyz."""

    def __init__(self, h, kind, c_in, channels, batch_norm, K, M, final_conv):
        super().__init__()
        L = len(h.levels) - 1
        layers = []
        for i, level in enumerate(range(L, 0, -1)):
            last = i == L - 1 and not final_conv
            c = 3 if last else channels[i]
            layers += [Pool(h.levels[level].up), _conv(kind, h, level - 1, c_in, c, K, M)]
            if not last:
                layers += ([_VertexNorm(c)] if batch_norm else []) + [torch.nn.ReLU()]
            c_in = c
        if final_conv:
            layers.append(_conv(kind, h, 0, c_in, 3, K, M))
        self.net = torch.nn.Sequential(*layers)

    def forward(self, x):
        return self.net(x)


class GraphAE(torch.nn.Module):
    """CoMA (kind "cheb") or the multi-scale FeaStNet AE/VAE (kind "feast")."""

    def __init__(self, h: MeshHierarchy, kind: str, channels, latent: int, K: int = 6,
                 M: int = 16, variational: bool = False, kl_weight: float = 1e-3,
                 kl_warmup: int = 1000):
        super().__init__()
        self.kind, self.latent, self.variational = kind, latent, variational
        self.kl_weight, self.kl_warmup = kl_weight, kl_warmup
        bn = kind == "feast"
        self.coarse = (h.sizes()[-1], channels[-1])
        n = self.coarse[0] * self.coarse[1]
        self.encoder = _Encoder(h, kind, channels, bn, K, M)
        self.fc_enc = torch.nn.Linear(n, 2 * latent if variational else latent)
        self.fc_dec = torch.nn.Linear(latent, n)
        # CoMA mirrors its encoder and ends with an extra conv to xyz (000 Table 2); 001's
        # decoder has one conv per up-sampling, the last giving xyz.
        if kind == "cheb":
            dec = list(reversed(channels))
        else:
            dec = list(reversed(channels[:-1]))
        self.decoder = _Decoder(h, kind, channels[-1], dec, bn, K, M, final_conv=kind == "cheb")

    def _moments(self, x):
        e = self.fc_enc(self.encoder(x).flatten(1))
        return e.chunk(2, -1) if self.variational else (e, None)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """The latent code (the posterior mean for the VAE)."""
        return self._moments(x)[0]

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.fc_dec(z).reshape(-1, *self.coarse))

    def loss(self, x: torch.Tensor, step: int = 0):
        mu, logvar = self._moments(x)
        if not self.variational:
            y = self.decode(mu)
            if self.kind == "cheb":
                rec = (y - x).abs().mean()
                return rec, {"l1": rec.item()}
            rec = ((y - x) ** 2).sum(-1).mean()
            return rec, {"l2": rec.item()}
        z = mu + torch.randn_like(mu) * torch.exp(0.5 * logvar) if self.training else mu
        rec = ((self.decode(z) - x) ** 2).sum(-1).mean()
        kl = -0.5 * (1 + logvar - mu ** 2 - logvar.exp()).sum(-1).mean()
        w = self.kl_weight * min(1.0, (step + 1) / max(1, self.kl_warmup))
        return rec + w * kl, {"l2": rec.item(), "kl": kl.item(), "kl_weight": w}


class LocallyWeightedAE(torch.nn.Module):
    VARIANTS = ("full", "no_weights", "no_projection")

    def __init__(self, h: MeshHierarchy, weights: np.ndarray, latent: int = 64,
                 channels=(16, 16, 16, 32), K: int = 6, variant: str = "full",
                 cycle_weight: float = 1.0, seed: int = 0):
        super().__init__()
        if variant not in self.VARIANTS:
            raise ValueError(f"unknown LWAE variant {variant!r} ({', '.join(self.VARIANTS)})")
        P = h.sizes()[-1]
        weights = np.asarray(weights, np.float32)
        if weights.ndim != 2 or weights.shape[0] != P:
            raise ValueError(f"local weights must be ({P}, K) on the coarsest mesh, got "
                             f"{weights.shape}")
        self.variant, self.latent, self.cycle_weight = variant, latent, cycle_weight
        self.parts = weights.shape[1]
        W = np.full_like(weights, 1.0 / self.parts) if variant == "no_weights" else weights
        self.register_buffer("W", torch.from_numpy(W))
        self.register_buffer("W_nmf", torch.from_numpy(weights))   # the maps parts are scored on
        self.hierarchy = h
        self.coarse = (P, channels[-1])
        self.encoder = _Encoder(h, "cheb", channels, False, K, 16)
        self.fc_enc = torch.nn.Linear(P * channels[-1], latent)
        self.project = torch.nn.ModuleList(
            torch.nn.Linear(latent, latent, bias=False)
            for _ in range(self.parts if variant != "no_projection" else 0))
        self.vertex_w = torch.nn.Parameter(torch.randn(P, latent, channels[-1]) / latent ** 0.5)
        self.vertex_b = torch.nn.Parameter(torch.zeros(P, channels[-1]))
        self.decoder = _Decoder(h, "cheb", channels[-1], list(reversed(channels)), False, K, 16,
                                final_conv=True)
        self.gen = torch.Generator().manual_seed(seed)

    def encode_parts(self, x: torch.Tensor) -> torch.Tensor:
        """(B, K, Z) part codes."""
        f = self.encoder(x)                                           # (B, P, C)
        if self.variant == "no_projection":
            masked = f[:, None] * self.W.T[None, :, :, None]          # (B, K, P, C)
            return self.fc_enc(masked.flatten(2))
        z = self.fc_enc(f.flatten(1))
        return torch.stack([p(z) for p in self.project], 1)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encode_parts(x).flatten(1)

    def decode_parts(self, parts: torch.Tensor) -> torch.Tensor:
        G = torch.einsum("pk,bkz->bpz", self.W, parts)                # locally weighted codes
        g = torch.relu(torch.einsum("bpz,pzc->bpc", G, self.vertex_w) + self.vertex_b)
        return self.decoder(g)

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return self.decode_parts(z.reshape(len(z), self.parts, self.latent))

    def loss(self, x: torch.Tensor, step: int = 0):
        parts = self.encode_parts(x)
        rec = (self.decode_parts(parts) - x).abs().mean()
        if not self.cycle_weight or len(x) < 2:
            return rec, {"l1": rec.item()}
        # 000 ch. IV.D: shuffle each part code inside the batch, decode the mixtures, encode
        # them again, put every part back to its own mesh and decode: that must give x.
        B, K = len(x), self.parts
        perm = torch.stack([torch.randperm(B, generator=self.gen) for _ in range(K)], 1)
        k = torch.arange(K)
        mixed = self.decode_parts(parts[perm, k])
        again = self.encode_parts(mixed)
        restored = torch.empty_like(again)
        restored[perm, k] = again
        cyc = (self.decode_parts(restored) - x).abs().mean()
        return rec + self.cycle_weight * cyc, {"l1": rec.item(), "cycle": cyc.item()}


class PCAModel(torch.nn.Module):
    """x ~ mean + z C with the top principal directions C of the training meshes."""

    def __init__(self, n_vertices: int, latent: int):
        super().__init__()
        self.latent = latent
        self.register_buffer("mean", torch.zeros(n_vertices * 3))
        self.register_buffer("components", torch.zeros(latent, n_vertices * 3))

    def fit(self, x: np.ndarray) -> PCAModel:
        X = np.asarray(x, np.float64).reshape(len(x), -1)
        if self.latent > min(X.shape):
            raise ValueError(f"PCA latent {self.latent} exceeds the data's rank bound "
                             f"{min(X.shape)}")
        mean = X.mean(0)
        _, _, Vt = np.linalg.svd(X - mean, full_matrices=False)
        self.mean.copy_(torch.from_numpy(mean))
        self.components.copy_(torch.from_numpy(Vt[: self.latent]))
        return self

    def encode(self, x):
        return (x.flatten(1) - self.mean) @ self.components.T

    def decode(self, z):
        return (self.mean + z @ self.components).reshape(len(z), -1, 3)

    def loss(self, x, step: int = 0):
        rec = (self.decode(self.encode(x)) - x).abs().mean()
        return rec, {"l1": rec.item()}


def n_parameters(model: torch.nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())

