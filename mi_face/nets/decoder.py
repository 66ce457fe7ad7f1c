"""The model-based decoder + MoFA loss as a torch module, running in Dr.Jit through dr.wrap.

    loss = MoFADecoder(model, camera)(codes, images)       # (B,) per-image energy

Forward and backward run the Dr.Jit point integrator and losses (`integrators.point`,
`losses`) on the CPU tensors zero-copy (DLPack); torch autograd receives the gradient with
respect to the codes. A fresh random vertex subset is drawn per image and call when `samples`
is set (thesis eq. 4.13-4.14). Checked against finite differences and against the pure-torch
reference `nets.torch_decoder.TorchDecoder` in tests/nets.
"""

from __future__ import annotations

import torch

from ..backend import dr
from ..camera import Camera
from ..energy import LaneSampler
from ..integrators.point import PointIntegrator
from ..losses import LossWeights, energy


class MoFADecoder(torch.nn.Module):
    def __init__(self, model, camera: Camera, weights: LossWeights | None = None,
                 samples: int | None = None, seed: int = 0):
        super().__init__()
        self.model, self.camera = model, camera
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


def draw_lanes(dec, batch: int, landmarks_uv=None, landmarks_conf=None):
    """The lanes of a decoder's evaluation (`dec.sampler`): with the landmark vertices when
    landmarks are given and weighted (`dec.w.land`), for the landmark term."""
    if landmarks_uv is None or not dec.w.land:
        return dec.sampler.draw(batch)
    return dec.sampler.draw(batch, dec.model.landmarks, landmarks_uv.detach().numpy(),
                            landmarks_conf.detach().numpy())


def mofa_energy(dec, codes, images, lanes):
    """(B,) MoFA's energy of the codes (B, size) for images (B, H, W, 3), through dr.wrap;
    `dec` holds the integrator, camera, weights and layout (MoFA's decoder, or the
    multi-level decoder while its base level trains alone)."""
    @dr.wrap(source="torch", target="drjit")
    def wrapped(x, img):
        r = dec.integ.render(x, dec.camera, lanes.vertex_ids)
        return energy(r, img, dec.w, code=(x, dec.layout),
                      landmark_targets=lanes.landmark_targets, off_frame=True)

    return wrapped(codes, images)
