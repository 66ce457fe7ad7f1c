"""The model-based decoder + MoFA loss as a torch module, running in Dr.Jit through dr.wrap.

    loss = MoFADecoder(model, camera)(codes, images)       # (B,) per-image energy

Forward and backward run the Dr.Jit point integrator and losses (`integrators.point`,
`losses`) on the CPU tensors zero-copy (DLPack); torch autograd receives the gradient with
respect to the codes. A fresh random vertex subset is drawn per image and call when `samples`
is set (thesis eq. 4.13-4.14). Checked against finite differences and against the pure-torch
reference `nets.torch_decoder.TorchDecoder` in tests/nets. With `visibility`, the lanes the
camera cannot see leave the loss (`CameraVisibility`, shared by every network's decoder);
with `foreshortening`, each lane's photometric residual is weighed by its view cosine
(`losses.foreshortening`, every network too).
"""

from __future__ import annotations

import numpy as np
import torch

from ..backend import dr, mi
from ..camera import Camera
from ..energy import LaneSampler
from ..integrators.point import PointIntegrator
from ..losses import LossWeights, energy, foreshortening


class MoFADecoder(torch.nn.Module):
    def __init__(self, model, camera: Camera, weights: LossWeights | None = None,
                 samples: int | None = None, seed: int = 0, visibility: bool = False,
                 foreshortening: bool = False):
        super().__init__()
        self.model, self.camera = model, camera
        self.visibility = CameraVisibility(model) if visibility else None
        self.foreshortening = foreshortening
        self.w = weights or LossWeights()
        self.integ = PointIntegrator(model)
        self.layout = model.layout()
        self.sampler = LaneSampler(model.face_vertices, samples, seed)

    def forward(self, codes: torch.Tensor, images: torch.Tensor,
                landmarks_uv: torch.Tensor | None = None,
                landmarks_conf: torch.Tensor | None = None) -> torch.Tensor:
        """codes (B, size), images (B, H, W, 3) linear RGB; optional landmarks (B, 68, 2) px
        and confidences (B, 68) for the surrogate landmark term (eq. 4.9)."""
        lanes = draw_lanes(self, codes.shape[0], landmarks_uv, landmarks_conf)
        return mofa_energy(self, codes.float().contiguous(), images.float().contiguous(), lanes)


class CameraVisibility:
    """Which sampled lanes the camera sees: a ray cast from the camera centre against each
    image's own face (`integrators.transfer`), detached and held for the evaluation.

    The point integrator alone culls back faces only, so a front-facing vertex behind the
    nose, an ear's fold or a lip samples the pixel of the surface in front of it. On raster
    corpus images at the true codes those lanes are 15 % of the culled-visible ones and carry
    58 % of the squared photometric residual: a decoder without this mask trains the
    networks to explain an occluder's colour with shape (docs/notes/model-learning-log.md, "What the
    decoders saw"). Only camera visibility: no shadows (no correction)."""

    def __init__(self, model):
        from ..integrators.transfer import OcclusionCaster

        self.caster = OcclusionCaster(model.triangles, model.n_vertices, rays=1)

    def __call__(self, integ: PointIntegrator, camera: Camera, x: torch.Tensor,
                 vertex_ids: np.ndarray, vertex_offset: torch.Tensor | None = None):
        """The `transfer.Occlusion` of the B images at codes x (B, size) with optional vertex
        offsets (B, N * 3), for the lanes `vertex_ids` (B, S)."""
        from ..integrators.transfer import Occlusion

        B, N = x.shape[0], integ.model.n_vertices
        xt = mi.TensorXf(x.detach().float().cpu().contiguous().numpy())
        off = None if vertex_offset is None else \
            mi.Float(vertex_offset.detach().float().cpu().contiguous().numpy().ravel())
        r = integ.render(xt, camera, vertex_offset=off)  # every vertex: the occluder
        P = np.array(r.position).T.reshape(B, N, 3)
        n = np.array(r.normal).T.reshape(B, N, 3)
        ids = np.asarray(vertex_ids).reshape(B, -1)
        return Occlusion.stack([self.caster.occlusion(P[b], n[b], shadows=False,
                                                      vertex_ids=ids[b]) for b in range(B)])


def draw_lanes(dec, batch: int, landmarks_uv=None, landmarks_conf=None):
    """The lanes of a decoder's evaluation (`dec.sampler`): with the landmark vertices when
    landmarks are given and weighted (`dec.w.land`), for the landmark term."""
    if landmarks_uv is None or not dec.w.land:
        return dec.sampler.draw(batch)
    return dec.sampler.draw(batch, dec.model.landmarks, landmarks_uv.detach().numpy(),
                            landmarks_conf.detach().numpy())


def lane_weights(dec, render) -> mi.Float | None:
    """The photometric term's lane weights of a decoder's render: its foreshortening when
    the decoder has it on, else none."""
    return foreshortening(render, off_frame=True) if dec.foreshortening else None


def mofa_energy(dec, codes, images, lanes):
    """(B,) MoFA's energy of the codes (B, size) for images (B, H, W, 3), through dr.wrap;
    `dec` holds the integrator, camera, weights and layout (MoFA's decoder, or the
    multi-level decoder while its base level trains alone)."""
    occlusion = None if dec.visibility is None else \
        dec.visibility(dec.integ, dec.camera, codes, lanes.vertex_ids)

    @dr.wrap(source="torch", target="drjit")
    def wrapped(x, img):
        r = dec.integ.render(x, dec.camera, lanes.vertex_ids, occlusion=occlusion)
        return energy(r, img, dec.w, code=(x, dec.layout),
                      landmark_targets=lanes.landmark_targets, off_frame=True,
                      lane_weights=lane_weights(dec, r))

    return wrapped(codes, images)
