"""The multi-level face model of thesis ch. 5: a base 3DMM plus learned correctives.

    v_f = v_b(alpha) + F_g(delta_g | Theta_g)          (eq. 5.1, geometry)
    r_f = r_b(beta)  + F_r(delta_r | Theta_r)          (eq. 5.2, reflectance)

F is linear here, F(delta | Theta) = sum_k delta_k Theta_k, the variant the thesis found best
(Fig. 5.6). The encoder regresses the base code, the corrective coefficients delta_g, delta_r
and the final level's own light (ch. 5.5.3: the two levels' light is "independently regressed");
the bases Theta are trained with it and fixed at test time.

    net = MultiLevelNet(model, encoder, geometry=64, reflectance=64)
    code = net(images)                                   # MultiLevelCode
    loss = MultiLevelDecoder(model, camera)(code, images, landmarks, confidence)   # (B,)

The decoder renders both levels with the Dr.Jit point integrator through `dr.wrap` and
evaluates `losses.multilevel_energy` (eq. 5.6-5.15): the base level with the vertex samples
of MoFA (eq. 4.13), the final level at every face vertex, since the reflectance priors run over
mesh neighbours. Long notes and the experiment: docs/model_learning.md,
"Multi-level correctives (ch. 5)".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from ..backend import dr, mi
from ..camera import Camera
from ..energy import LaneSampler
from ..geometry import edges as mesh_edges
from ..integrators.point import PointIntegrator
from ..losses import CorrectiveTerms, CorrectiveWeights, LossWeights, multilevel_energy
from .decoder import CameraVisibility, draw_lanes, lane_weights, mofa_energy
from .encoders import PART_SCALE, Encoder

# Initial RMS size of one corrective mode: 1 mm of displacement, 0.05 of reflectance.
INITIAL_SCALE = {"geometry": 1.0, "reflectance": 0.05}


@dataclass
class MultiLevelCode:
    """What the network gives for B images: the base code (B, size) with the base light, the
    final level's light (B, 27), the corrective coefficients delta_g (B, C_g) and delta_r
    (B, C_r), and the correctives they decode to, F_g (B, N * 3) mm and F_r (B, N * 3)."""

    base: torch.Tensor
    final_gamma: torch.Tensor
    geometry: torch.Tensor
    reflectance: torch.Tensor
    vertex_offset: torch.Tensor
    albedo_offset: torch.Tensor

    def final(self, layout) -> torch.Tensor:
        """(B, size): the base code with the final level's light."""
        g = layout.slices()["gamma"]
        return torch.cat([self.base[:, :g.start], self.final_gamma, self.base[:, g.stop:]], 1)

    def detach(self) -> MultiLevelCode:
        return MultiLevelCode(*(t.detach() for t in (
            self.base, self.final_gamma, self.geometry, self.reflectance, self.vertex_offset,
            self.albedo_offset)))


def skin_constancy_mask(model) -> np.ndarray:
    """(N,) the vertices of eq. 5.14's skin mask: the model's skin region without the area
    where beards grow (the thesis leaves "regions that may have facial hair" out)."""
    from ..data.skin_detail import beard_region

    skin = model.regions.get("skin", model.face_mask) & model.face_mask
    if (model.landmarks >= 0).all():
        front = model.vertex_normals()[:, 2] > 0
        skin &= beard_region(model.mean_shape, model.landmarks, front) < 0.5
    return skin


class Correctives(nn.Module):
    """Linear corrective bases Theta_g (C_g, N, 3) in mm and Theta_r (C_r, N, 3).

    Both start as smooth fields, the face area's manifold harmonics (`model.albedo`), one axis
    or colour channel each, at `INITIAL_SCALE`: a start that is neither zero (delta's gradient
    would be zero with it) nor noise that the smoothness prior has to remove first."""

    def __init__(self, model, geometry: int, reflectance: int):
        super().__init__()
        from ..model.albedo import manifold_harmonics

        self.n_vertices = model.n_vertices
        need = max(geometry, reflectance)
        face, fields = manifold_harmonics(model, max(1, -(-need // 3)))
        for name, size in (("geometry", geometry), ("reflectance", reflectance)):
            theta = np.zeros((size, model.n_vertices, 3), np.float32)
            for k in range(size):
                theta[k, face, k % 3] = INITIAL_SCALE[name] * fields[:, k // 3]
            setattr(self, name, nn.Parameter(torch.from_numpy(theta)))

    def forward(self, delta_g: torch.Tensor, delta_r: torch.Tensor):
        """(F_g, F_r), each (B, N * 3), for coefficients delta_g (B, C_g), delta_r (B, C_r)."""
        flat = lambda t: t.reshape(t.shape[0], -1)  # noqa: E731
        return delta_g @ flat(self.geometry), delta_r @ flat(self.reflectance)


class MultiLevelNet(nn.Module):
    """The base encoder, three more zero-initialised heads on its features (delta_g, delta_r,
    the final light as a change of the base light) and the corrective bases. At the start
    the final level equals the base level, so a pre-trained base starts where it was."""

    def __init__(self, model, encoder: Encoder, geometry: int = 64, reflectance: int = 64):
        super().__init__()
        self.encoder = encoder
        self.layout = model.layout()
        features = encoder.backbone.out_features
        self.heads = nn.ModuleDict({"geometry": nn.Linear(features, geometry),
                                    "reflectance": nn.Linear(features, reflectance),
                                    "light": nn.Linear(features, 27)})
        for lin in self.heads.values():
            nn.init.zeros_(lin.weight)
            nn.init.zeros_(lin.bias)
        self.correctives = Correctives(model, geometry, reflectance)

    def forward(self, images: torch.Tensor) -> MultiLevelCode:
        """images (B, 3, H, W) linear RGB in [0, 1] -> MultiLevelCode."""
        f = self.encoder.features(images)
        base = self.encoder.head(f)
        g = self.layout.slices()["gamma"]
        delta_g, delta_r = self.heads["geometry"](f), self.heads["reflectance"](f)
        # The final light as a change of the base light, on the base head's gamma scale.
        return MultiLevelCode(base, base[:, g] + PART_SCALE["gamma"] * self.heads["light"](f),
                              delta_g, delta_r, *self.correctives(delta_g, delta_r))

    def param_groups(self, lr: float, part_lr: dict | None = None,
                     corrective_lr: dict | None = None) -> list[dict]:
        """The base encoder's groups (`Encoder.param_groups`), then the geometry correctives
        (head and basis) and the reflectance correctives (head, basis and the final light) at
        `lr` times their `corrective_lr` multipliers (thesis ch. 5.5.3: 5x and 10x the base
        network's rate)."""
        rates = {**CORRECTIVE_LR, **(corrective_lr or {})}
        groups = self.encoder.param_groups(lr, part_lr)
        groups.append({"params": [*self.heads["geometry"].parameters(),
                                  self.correctives.geometry],
                       "lr": lr * rates["geometry"], "name": "geometry_correctives"})
        groups.append({"params": [*self.heads["reflectance"].parameters(),
                                  *self.heads["light"].parameters(),
                                  self.correctives.reflectance],
                       "lr": lr * rates["reflectance"], "name": "reflectance_correctives"})
        return groups


CORRECTIVE_LR = {"geometry": 5.0, "reflectance": 10.0}


class MultiLevelDecoder(torch.nn.Module):
    """Both levels rendered in Dr.Jit and the multi-level energy, as a torch module (dr.wrap).

    With `render_final` False (the base pre-training of ch. 5.5.3) only the base level is
    rendered and the energy is MoFA's."""

    def __init__(self, model, camera: Camera, weights: LossWeights | None = None,
                 corrective_weights: CorrectiveWeights | None = None,
                 samples: int | None = None, seed=0, visibility: bool = False,
                 foreshortening: bool = False):
        super().__init__()
        self.model, self.camera = model, camera
        self.visibility = CameraVisibility(model) if visibility else None
        self.foreshortening = foreshortening
        self.w = weights or LossWeights()
        self.cw = corrective_weights or CorrectiveWeights()
        self.render_final = True
        self.integ = PointIntegrator(model)
        self.layout = model.layout()
        self.sampler = LaneSampler(model.face_vertices, samples, seed)
        N = model.n_vertices
        self.final_lanes = np.asarray(model.face_vertices, np.int64)  # (S,) every face vertex
        lane_of = np.full(N, -1, np.int64)
        lane_of[self.final_lanes] = np.arange(len(self.final_lanes))
        e = mesh_edges(model.triangles)
        degree = np.bincount(e.ravel(), minlength=N)
        self.inverse_degree = 1.0 / np.maximum(degree, 1)
        self.edges = e
        inner = e[(lane_of[e] >= 0).all(1)]
        self.lane_edges = lane_of[inner]
        self.skin_lanes = lane_of[skin_constancy_mask(model)]
        self.skin_lanes = self.skin_lanes[self.skin_lanes >= 0]
        self._fixed = {}  # batch size -> `_fixed_indices`

    def forward(self, code: MultiLevelCode, images: torch.Tensor,
                landmarks_uv: torch.Tensor | None = None,
                landmarks_conf: torch.Tensor | None = None) -> torch.Tensor:
        """(B,) energies of the batch's codes for images (B, H, W, 3) linear RGB; optional
        landmarks (B, 68, 2) px and confidences (B, 68) for eq. 5.10."""
        B = code.base.shape[0]
        lanes = draw_lanes(self, B, landmarks_uv, landmarks_conf)
        images = images.float().contiguous()
        base = code.base.float().contiguous()
        if not self.render_final:
            return mofa_energy(self, base, images, lanes)
        return _multilevel_energy(self, base, code.final(self.layout).float().contiguous(),
                                  code.vertex_offset.float().contiguous(),
                                  code.albedo_offset.float().contiguous(), images, lanes,
                                  self._terms_indices(B))

    def _terms_indices(self, B: int) -> dict:
        """The batch's index arrays of `losses.CorrectiveTerms` (offsets per image); the skin
        pairs G_i are drawn afresh (from the sampler's stream, so a resumed run repeats
        them)."""
        S = len(self.final_lanes)
        M = len(self.skin_lanes)
        k = self.cw.constancy_pairs
        partners = self.skin_lanes[self.sampler.rng.integers(0, M, (B, M, k))]
        own = np.broadcast_to(self.skin_lanes[None, :, None], (B, M, k))
        off = np.arange(B)[:, None, None]
        return {**self._fixed_indices(B),
                "skin": ((own + off * S).ravel(), (partners + off * S).ravel()), "skin_lanes": M}

    def _fixed_indices(self, B: int) -> dict:
        """The index arrays that depend on the batch size only, built once per size (not at
        every training step)."""
        if B not in self._fixed:
            N, S = self.model.n_vertices, len(self.final_lanes)
            self._fixed[B] = {"mesh": _batched(self.edges, B, N),
                              "lane": _batched(self.lane_edges, B, S),
                              "inverse_degree": np.tile(self.inverse_degree, B)}
        return self._fixed[B]


def _batched(e: np.ndarray, B: int, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Edges (E, 2) of one image repeated for B images of n entries each."""
    off = (np.arange(B) * n)[:, None]
    return (e[:, 0][None] + off).ravel(), (e[:, 1][None] + off).ravel()


def _u32(a) -> mi.UInt32:
    return mi.UInt32(np.ascontiguousarray(a, dtype=np.uint32))


def _multilevel_energy(dec: MultiLevelDecoder, base, final, F_g, F_r, images, lanes, idx):
    B = base.shape[0]
    final_ids = np.broadcast_to(dec.final_lanes, (B, len(dec.final_lanes)))
    occ_b = occ_f = None
    if dec.visibility is not None:  # each level's own shape hides its own lanes
        occ_b = dec.visibility(dec.integ, dec.camera, base, lanes.vertex_ids)
        occ_f = dec.visibility(dec.integ, dec.camera, final, final_ids, F_g)

    @dr.wrap(source="torch", target="drjit")
    def wrapped(xb, xf, fg, fr, img):
        rb = dec.integ.render(xb, dec.camera, lanes.vertex_ids, occlusion=occ_b)
        rf = dec.integ.render(xf, dec.camera, final_ids, vertex_offset=fg.array,
                              albedo_offset=fr.array, occlusion=occ_f)
        terms = CorrectiveTerms(
            geometry=dr.unravel(mi.Vector3f, fg.array), n_vertices=dec.model.n_vertices,
            mesh_edges=tuple(map(_u32, idx["mesh"])),
            inverse_degree=mi.Float(idx["inverse_degree"].astype(np.float32)),
            lane_edges=tuple(map(_u32, idx["lane"])),
            skin_pairs=tuple(map(_u32, idx["skin"])), skin_lanes=idx["skin_lanes"])
        return multilevel_energy(rb, rf, img, dec.w, dec.cw, terms, code=(xb, dec.layout),
                                 landmark_targets=lanes.landmark_targets, off_frame=True,
                                 lane_weights=(lane_weights(dec, rb), lane_weights(dec, rf)))

    return wrapped(base, final, F_g, F_r, images)
