"""An encoder's prediction as the start of a fit (MoFA + Opt, `mi-face fit --init`).

A MoFA encoder gives start codes. A multi-level network (`nets.multilevel`) gives both of its
levels: the base code with the final level's light, and the person's correctives, folded into
the model that the fit then runs on (its mean shape and albedo moved by F_g and F_r, averaged
over the person's images), so that the landmark stage and Opt start from, and refine on top
of, the final level. An FML network (`nets.fml`) reads all the person's images at once (its
multi-frame identity branch) and its learned identity and appearance become the fitted
model's mean shape and albedo; the fit's own identity and albedo modes refine on top.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from ..camera import Camera
from ..errors import ConfigError
from .train import load_encoder


@dataclass(frozen=True)
class Start:
    """The codes (B, size) float64 that start a fit of `model`: the given model, or for a
    multi-level network the model with the person's correctives folded in."""

    codes: np.ndarray
    model: object


def predict_start(checkpoint, model, camera: Camera, images: list[np.ndarray]) -> Start:
    """The start of a fit of the images (H, W, 3) linear RGB (one person) from the network
    of `checkpoint`; refused when it was trained for another model or image size. A network
    trained on the model's first identity modes (`identity_modes`) predicts zeros for the
    others."""
    from .fml import FMLNet, frame_model
    from .multilevel import MultiLevelNet

    net, net_model, net_camera, _ = load_encoder(checkpoint)
    fml = isinstance(net, FMLNet)
    _check_leading_modes(net_model, model)
    if fml:
        net_model = frame_model(net_model)
    if (net_camera.width, net_camera.height) != (camera.width, camera.height):
        raise ConfigError(f"--init: the encoder expects {net_camera.width}x"
                          f"{net_camera.height} images")
    with torch.no_grad():
        x = torch.from_numpy(np.stack(images).astype(np.float32)).permute(0, 3, 1, 2)
        out = net(x.contiguous(), len(images)) if fml else net(x.contiguous())
    lay = net_model.layout()
    codes = (out.final(lay) if isinstance(net, MultiLevelNet) else out.frames if fml
             else out).double().numpy()
    codes = _with_leading_modes(codes, lay, model.layout())
    if not (fml or isinstance(net, MultiLevelNet)):
        return Start(codes, model)
    N = model.n_vertices
    shape = out.vertex_offset.double().numpy().reshape(-1, N, 3).mean(0)
    albedo = out.albedo.double().numpy().reshape(-1, N, 3).mean(0) if fml else \
        model.albedo_mean + out.albedo_offset.double().numpy().reshape(-1, N, 3).mean(0)
    personal = dataclasses.replace(
        model, name=f"{model.name}+{'fml' if fml else 'correctives'}",
        mean_shape=model.mean_shape + shape, albedo_mean=np.clip(albedo, 0.0, 1.0))
    return Start(codes, personal)


def _check_leading_modes(net_model, model) -> None:
    """Refused unless the network's model is the fitted model or keeps its first identity
    modes (`identity_modes`); the expression and albedo must match."""
    k = net_model.n_id
    same = (net_model.n_vertices == model.n_vertices and net_model.n_exp == model.n_exp
            and net_model.n_alb == model.n_alb and k <= model.n_id)
    if not same or not np.array_equal(net_model.id_basis, model.id_basis[:k]):
        raise ConfigError("--init: the checkpoint was trained for another model")


def _with_leading_modes(codes: np.ndarray, lay, target) -> np.ndarray:
    """Codes of layout `lay` in layout `target`, whose parts are as long or longer (more
    identity or albedo modes): the modes `lay` lacks are zero, the rest is copied."""
    if lay.size == target.size:
        return codes
    out = np.zeros((len(codes), target.size))
    s, t = lay.slices(), target.slices()
    for name in s:
        n = s[name].stop - s[name].start
        out[:, t[name].start:t[name].start + n] = codes[:, s[name]]
    return out
