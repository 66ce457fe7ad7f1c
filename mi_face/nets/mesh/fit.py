"""A trained mesh-AE decoder as the shape model of analysis-by-synthesis fitting.

The decoder's meshes live on a decimated subset of the face model's face region
(`data.generate`); the barycentric up-sampling matrix of that decimation carries them back to
every face vertex, so the point integrator, the landmarks and the error metrics of the linear
model apply unchanged:

    V(u) = U_face * (scale * decoder(mu + L u) + mean),    u ~ N(0, I),

with (mu, L L^T) the mean and covariance of the training meshes' codes (the VAE: mu = 0,
L = I), so the prior on the latent is w_reg |u|^2, in the same units as alpha's.
Pose, albedo and light stay the linear model's (beta, rotation, translation, gamma).
The energy (photometric l2,1 + landmarks + regulariser, the Opt weights) runs in Dr.Jit
through `dr.wrap`; torch's Adam moves u and the code together, from the landmark stage's pose.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from ...backend import dr
from ...camera import Camera
from ...energy import LaneSampler
from ...errors import ConfigError
from ...fitting.adam import LEARNING_RATES
from ...fitting.problem import OPT_WEIGHTS, Observation, landmark_lanes_args
from ...integrators.point import PointIntegrator
from ...losses import LossWeights, energy, image_tensor
from .layers import to_torch_sparse
from .sampling import sampling_matrices
from .train import latent_gaussian, load_trained


class AEShapeModel:
    """V(u) on the face region of `model` from the mesh-AE `checkpoint` trained on it."""

    def __init__(self, checkpoint, model):
        trained = load_trained(checkpoint)
        self.net, self.cfg, self.norm, ds = trained.net, trained.cfg, trained.norm, trained.ds
        face = model.face_mask
        self.face_model = model.restricted(face)
        face_ids = np.flatnonzero(face)
        where = np.searchsorted(face_ids, ds.model_vertices)
        if ds.n_vertices and (where.max() >= len(face_ids)
                              or not np.array_equal(face_ids[where], ds.model_vertices)):
            raise ConfigError(f"the mesh-AE was trained on another model than {model.name}")
        # Carry the decoded (decimated) vertices to every vertex of the face region.
        fm = self.face_model
        used = np.unique(fm.triangles)
        index = np.full(fm.n_vertices, -1, np.int64)
        index[used] = np.arange(len(used))
        self.kept_face = where                  # face-model index of each decoded vertex
        kept = np.searchsorted(used, where)
        _, up = sampling_matrices(fm.mean_shape[used], index[fm.triangles], kept, ds.triangles)
        place = sp.csr_matrix((np.ones(len(used)), (used, np.arange(len(used)))),
                              shape=(fm.n_vertices, len(used)))
        self.up = to_torch_sparse(place @ up, torch.float32)
        # vertices in no triangle (landmark helpers of some models) keep the mean shape
        self.isolated = np.setdiff1d(np.arange(fm.n_vertices), used)
        self.mu, self.L = latent_gaussian(trained)

    @property
    def latent(self) -> int:
        return len(self.mu)

    @torch.no_grad()
    def latent_of(self, V_face: np.ndarray) -> np.ndarray:
        """u of a face-region shape through the encoder: the latent that starts a fit from
        another estimate (e.g. the linear model's landmark fit)."""
        z = self.net.encode(self.norm(V_face[self.kept_face][None]))[0]
        return torch.linalg.solve_triangular(self.L, (z - self.mu)[:, None],
                                             upper=False)[:, 0].numpy()

    def vertices(self, u: torch.Tensor) -> torch.Tensor:
        """(N_face, 3) mm, differentiable in u (latent, prior units)."""
        x = self.net.decode((self.mu + self.L @ u)[None])[0]
        V = x * self.norm.scale + torch.from_numpy(self.norm.mean)
        V = torch.sparse.mm(self.up, V)
        if len(self.isolated):   # vertices in no triangle keep the mean shape
            V = V.index_put((torch.from_numpy(self.isolated),), torch.from_numpy(
                self.face_model.mean_shape[self.isolated].astype(np.float32)))
        return V


@dataclass
class AEFitResult:
    x: np.ndarray           # the face model's code (alpha, delta unused)
    u: np.ndarray           # the latent in prior units
    vertices: np.ndarray    # (N_face, 3) mm
    energies: list
    seconds: float


def fit_ae(shape: AEShapeModel, camera: Camera, obs: Observation, x0: np.ndarray,
           iterations: int = 200, lr_latent: float = 0.03, samples: int | None = 2000,
           weights: LossWeights = OPT_WEIGHTS, seed: int = 0,
           u0: np.ndarray | None = None) -> AEFitResult:
    """Adam on (u, beta, rotation, translation, gamma) of the face model's code x0 (from the
    landmark stage), minimising the Opt energy with V = V(u), from u0 (default 0: the mean
    of the training codes)."""
    t0 = time.perf_counter()
    model = shape.face_model
    lay = model.layout()
    s = lay.slices()
    integ = PointIntegrator(model)
    if not obs.has_landmarks:
        raise ConfigError("the mesh-AE fit needs landmarks (for the initial pose)")
    landmarks = landmark_lanes_args(model, obs, weights, camera, x0)  # as Opt's
    sampler = LaneSampler(np.setdiff1d(model.face_vertices, shape.isolated), samples, seed)
    target = image_tensor(obs.image)
    x0 = np.asarray(x0, np.float32).copy()
    x0[s["alpha"]], x0[s["delta"]] = 0.0, 0.0      # the decoder is the shape now
    lr = np.zeros(lay.size, np.float32)
    for p in ("beta", "rotation", "translation", "gamma"):
        lr[s[p]] = LEARNING_RATES[p]
    # x = x0 + lr * d with Adam at rate 1 on d: one learning rate per code entry (Adam's step
    # does not scale with the gradient, so scaling gradients instead would not do).
    base, rate = torch.from_numpy(x0)[None], torch.from_numpy(lr)[None]
    d = torch.zeros_like(base, requires_grad=True)
    u = torch.zeros(shape.latent) if u0 is None else torch.tensor(u0, dtype=torch.float32)
    u.requires_grad_(True)
    opt = torch.optim.Adam([{"params": [u], "lr": lr_latent}, {"params": [d], "lr": 1.0}])
    energies = []
    for _ in range(iterations):
        lanes = sampler.draw(1, *landmarks)
        V = shape.vertices(u).reshape(-1)
        x = base + rate * d
        e = _energy(integ, camera, lay, weights, lanes, target, V, x)
        e = e.sum() + weights.reg * (u * u).sum()
        if not torch.isfinite(e):
            raise ConfigError("the mesh-AE fit diverged (non-finite energy)")
        opt.zero_grad()
        e.backward()
        opt.step()
        energies.append(float(e.detach()))
    with torch.no_grad():
        V = shape.vertices(u).numpy().astype(np.float64)
        x = (base + rate * d).numpy()[0].astype(np.float64)
    return AEFitResult(x, u.detach().numpy(), V,
                       energies, time.perf_counter() - t0)


def _energy(integ, camera, lay, w, lanes, target, V, x):
    @dr.wrap(source="torch", target="drjit")
    def wrapped(V, x):
        r = integ.render(x, camera, lanes.vertex_ids, vertices=V.array)
        return energy(r, target, w, code=(x, lay), landmark_targets=lanes.landmark_targets)

    return wrapped(V, x)
