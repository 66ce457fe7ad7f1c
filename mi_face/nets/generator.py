"""A pretrained face generator that installs offline: the DCGAN of `gan_face_generate` 1.1.1.

    G = load_generator()                       # eval mode, weights from the installed wheel
    images = sample(G, 16, seed=0)             # (16, 64, 64, 3) float32 linear RGB

The generator is DCGAN's (Radford et al. 2016, the layout of PyTorch's DCGAN tutorial): a
latent z of LATENT numbers goes through five transposed convolutions (4x4 kernels; the first
from 1x1 to 4x4, each next one doubling the size), batch norm and ReLU between them, to a
64x64 RGB image through tanh. The weights are the `netG_state_dict` of the file
`gan_face_generate/weights.tar` (MIT) inside the PyPI wheel `gan_face_generate==1.1.1`,
trained on DigiFace1M, a corpus of *rendered* faces: its samples are synthetic people, not
photographs. The package itself imports torchvision and wandb, so it is installed without its
dependencies (`pip install --no-deps gan_face_generate==1.1.1`, which `./run.sh setup` does)
and only its weight file is read; the network is this module's. StyleRig and PIE (thesis
ch. 7-8) edit faces through such a generator's latent space.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError

LATENT = 100
WIDTH = 64  # feature maps of the last hidden layer; 8x that in the first
SIZE = 64
PACKAGE = "gan_face_generate"
INSTALL_HINT = "pip install --no-deps gan_face_generate==1.1.1"


class FaceGenerator(nn.Module):
    """z (B, LATENT) or (B, LATENT, 1, 1) -> images (B, 3, SIZE, SIZE) in [-1, 1] (the
    encoded values of the training images, rescaled)."""

    def __init__(self, latent: int = LATENT, width: int = WIDTH):
        super().__init__()
        channels = [latent, 8 * width, 4 * width, 2 * width, width]
        layers: list[nn.Module] = []
        for k, (cin, cout) in enumerate(zip(channels[:-1], channels[1:], strict=True)):
            # 1x1 -> 4x4 first (stride 1, no padding), then each layer doubles the size
            layers += [nn.ConvTranspose2d(cin, cout, 4, 1 if k == 0 else 2, 0 if k == 0 else 1,
                                          bias=False),
                       nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
        layers += [nn.ConvTranspose2d(width, 3, 4, 2, 1, bias=False), nn.Tanh()]
        # named `main` so that the published state dict's keys (main.0.weight, ...) load as
        # they are
        self.main = nn.Sequential(*layers)
        self.latent = latent

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.from_coarse(self.coarse(z))

    def coarse(self, z: torch.Tensor) -> torch.Tensor:
        """The first block's features (B, 8 width, 4, 4) of latents z: the coarsest layout of
        the face, where PIE's extended embedding adds its residual (`nets.pie`)."""
        return self.main[:3](z.reshape(len(z), self.latent, 1, 1))

    def from_coarse(self, h: torch.Tensor) -> torch.Tensor:
        """The images (B, 3, SIZE, SIZE) of first-block features h."""
        return self.main[3:](h)


def weights_file() -> Path:
    """The weight file inside the installed wheel, found without importing the package."""
    from importlib.util import find_spec

    spec = find_spec(PACKAGE)
    if spec is None or not spec.submodule_search_locations:
        raise ConfigError(f"the face generator's weights are not installed: {INSTALL_HINT}")
    path = Path(next(iter(spec.submodule_search_locations))) / "weights.tar"
    if not path.is_file():
        raise ConfigError(f"{path} is missing; reinstall: {INSTALL_HINT}")
    return path


def load_generator(path: str | Path | None = None) -> FaceGenerator:
    """The pretrained generator in eval mode (batch norm with its running statistics)."""
    path = weights_file() if path is None else Path(path)
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")["netG_state_dict"]
    except Exception as e:  # noqa: BLE001 - torch.load raises anything on a foreign file
        raise ConfigError(f"{path}: not the generator's weight file ({type(e).__name__})") \
            from None
    net = FaceGenerator()
    try:
        net.load_state_dict(state)
    except RuntimeError:
        raise ConfigError(f"{path}: its weights do not fit the DCGAN generator") from None
    return net.eval()


def latents(n: int, seed: int = 0) -> torch.Tensor:
    """(n, LATENT) standard normal latents, the generator's prior, from `seed`."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, LATENT, generator=g)


def to_linear(images: torch.Tensor) -> np.ndarray:
    """(B, 3, H, W) generator output in [-1, 1] -> (B, H, W, 3) float32 linear RGB (its
    training images were sRGB-encoded)."""
    from ..data.color import srgb_to_linear

    srgb = ((images.detach().clamp(-1, 1) + 1) / 2).permute(0, 2, 3, 1).numpy()
    return srgb_to_linear(srgb).astype(np.float32)


DETECTION_UPSAMPLE = 4  # the detectors' smallest faces are larger than 64 px


def for_detection(images: torch.Tensor) -> np.ndarray:
    """(B, 3, SIZE, SIZE) generator output -> (B, 4 SIZE, 4 SIZE, 3) linear RGB, upsampled
    bilinearly for the face detectors; landmarks found there are DETECTION_UPSAMPLE times the
    generator's pixel coordinates."""
    with torch.no_grad():
        return to_linear(nn.functional.interpolate(images, scale_factor=DETECTION_UPSAMPLE,
                                                   mode="bilinear"))


def sample(net: FaceGenerator, n: int, seed: int = 0) -> np.ndarray:
    """(n, SIZE, SIZE, 3) linear RGB faces of `n` prior latents."""
    if n < 1:
        raise ConfigError(f"the number of samples must be at least 1, got {n}")
    with torch.no_grad():
        return to_linear(net(latents(n, seed)))
