"""An encoder's codes as the start of a fit (MoFA + Opt, `mi-face fit --init`)."""

from __future__ import annotations

import numpy as np
import torch

from ..camera import Camera
from ..errors import ConfigError
from .train import load_encoder


def predict_codes(checkpoint, model, camera: Camera, images: list[np.ndarray]) -> np.ndarray:
    """(B, size) float64 codes that the encoder of `checkpoint` predicts for the images
    (H, W, 3) linear RGB; refused when it was trained for another model or image size."""
    encoder, enc_model, enc_camera, _ = load_encoder(checkpoint)
    if enc_model.layout().size != model.layout().size:
        raise ConfigError("--init: the checkpoint was trained for another model")
    if (enc_camera.width, enc_camera.height) != (camera.width, camera.height):
        raise ConfigError(f"--init: the encoder expects {enc_camera.width}x"
                          f"{enc_camera.height} images")
    with torch.no_grad():
        x = torch.from_numpy(np.stack(images).astype(np.float32))
        return encoder(x.permute(0, 3, 1, 2).contiguous()).double().numpy()
