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
        B = codes.shape[0]
        if landmarks_uv is not None and self.w.land:
            lanes = self.sampler.draw(B, self.model.landmarks, landmarks_uv.detach().numpy(),
                                      landmarks_conf.detach().numpy())
        else:
            lanes = self.sampler.draw(B)
        return _energy(self, codes.float().contiguous(), images.float().contiguous(), lanes)


def _energy(dec: MoFADecoder, codes, images, lanes):
    @dr.wrap(source="torch", target="drjit")
    def wrapped(x, img):
        r = dec.integ.render(x, dec.camera, lanes.vertex_ids)
        return energy(r, img, dec.w, code=(x, dec.layout),
                      landmark_targets=lanes.landmark_targets, off_frame=True)

    return wrapped(codes, images)
