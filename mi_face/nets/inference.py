"""An encoder's prediction as the start of a fit (MoFA + Opt, `mi-face fit --init`).

A MoFA encoder gives start codes. A multi-level network (`nets.multilevel`) gives both of its
levels: the base code with the final level's light, and the person's correctives, folded into
the model that the fit then runs on (its mean shape and albedo moved by F_g and F_r, averaged
over the person's images), so that the landmark stage and Opt start from, and refine on top
of, the final level. An FML network (`nets.fml`) reads all the person's images at once (its
multi-frame identity branch) and its learned identity and appearance become the fitted
model's mean shape and albedo; the fit's own identity and albedo modes refine on top.

A photo of any size is framed as the network's training images were (`Framing`): the face's
landmarks are moved and scaled so that they sit where, and spread as far as, the mean face's
do at the training corpus's mean pose (frontal, 600 mm in front of the network's camera), the
crop is resampled to the network's size, and the prediction is mapped back: its landmark
vertices, projected by the network's camera, are carried to the photo by the inverse of the
crop, and its pose is refitted to them through the photo's camera (shape held). Images of
exactly the network's size without landmarks (its own renders) go in as they are.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import torch

from ..camera import Camera
from ..data.framing import Framing
from ..errors import ConfigError
from .train import load_encoder


@dataclass(frozen=True)
class Start:
    """The codes (B, size) float64 that start a fit of `model`: the given model, or for a
    multi-level network the model with the person's correctives folded in."""

    codes: np.ndarray
    model: object


class Encoder:
    """A `mi-face train` checkpoint loaded once, predicting starts for many photos."""

    def __init__(self, checkpoint):
        from .fml import FMLNet
        from .multilevel import MultiLevelNet

        self.net, self.net_model, self.camera, _ = load_encoder(checkpoint)
        self.fml = isinstance(self.net, FMLNet)
        self.multilevel = isinstance(self.net, MultiLevelNet)
        if self.camera.width != self.camera.height:
            raise ConfigError("--init: the encoder's images are not square")

    @property
    def changes_model(self) -> bool:
        """Whether a start folds the person into the model (multi-level and FML networks)."""
        return self.fml or self.multilevel

    def predict(self, model, camera: Camera, observations: list) -> Start:
        """See `predict_start`."""
        return _predict(self, model, camera, observations)


def predict_start(checkpoint, model, camera: Camera, observations: list) -> Start:
    """The start of a fit of the observations (`fitting.Observation`: linear RGB images of one
    person, with their landmarks) from the network of `checkpoint`, each face framed as the
    network's training images were (see the module docstring); refused when the network was
    trained for another model, or when an image neither has landmarks nor the network's size.
    A network trained on the model's first identity modes (`identity_modes`) predicts zeros
    for the others."""
    return Encoder(checkpoint).predict(model, camera, observations)


def _predict(encoder: Encoder, model, camera: Camera, observations: list) -> Start:
    from .fml import frame_model

    net, net_model, net_camera, fml = encoder.net, encoder.net_model, encoder.camera, \
        encoder.fml
    _check_leading_modes(net_model, model)
    if fml:
        net_model = frame_model(net_model)
    framings, images = [], []
    for obs in observations:
        if obs.landmarks is None:
            if (net_camera.width, net_camera.height) != (camera.width, camera.height):
                raise ConfigError(f"--init on a {camera.width}x{camera.height} image needs "
                                  "the face's landmarks to frame it (detected, or "
                                  f"--landmarks); the encoder reads {net_camera.width}x"
                                  f"{net_camera.height} images")
            framings.append(None)
            images.append(obs.image)
            continue
        used = np.isfinite(obs.landmarks).all(1) & (
            (obs.confidence > 0) | (obs.dense is not None))
        f = Framing.of(model, net_camera, obs.landmarks, used)
        framings.append(f)
        images.append(f.crop(obs.image, net_camera))
    with torch.no_grad():
        x = torch.from_numpy(np.stack(images).astype(np.float32)).permute(0, 3, 1, 2)
        out = net(x.contiguous(), len(images)) if fml else net(x.contiguous())
    lay = net_model.layout()
    codes = (out.final(lay) if encoder.multilevel else out.frames if fml
             else out).double().numpy()
    codes = _with_leading_modes(codes, lay, model.layout())
    if not encoder.changes_model:
        return Start(_posed_in_photo(model, net_camera, camera, codes, framings), model)
    N = model.n_vertices
    shape = out.vertex_offset.double().numpy().reshape(-1, N, 3).mean(0)
    albedo = out.albedo.double().numpy().reshape(-1, N, 3).mean(0) if fml else \
        model.albedo_mean + out.albedo_offset.double().numpy().reshape(-1, N, 3).mean(0)
    personal = dataclasses.replace(
        model, name=f"{model.name}+{'fml' if fml else 'correctives'}",
        mean_shape=model.mean_shape + shape, albedo_mean=np.clip(albedo, 0.0, 1.0))
    return Start(_posed_in_photo(personal, net_camera, camera, codes, framings), personal)


def _posed_in_photo(model, net_camera: Camera, camera: Camera, codes: np.ndarray,
                    framings: list) -> np.ndarray:
    """The codes with each framed image's pose refitted through the photo's camera to where
    its landmark vertices land in the photo (see the module docstring): Gauss-Newton on the
    six pose parameters, the shape held."""
    from ..fitting.landmark_init import least_squares_in_box

    lay = model.layout()
    out = codes.copy()
    ids = model.landmarks[model.landmarks >= 0]
    for b, framing in enumerate(framings):
        if framing is None:
            continue
        c = lay.split(codes[b])
        V = model.shape(c.alpha, c.delta)[ids]
        target = framing.to_photo(net_camera.project_posed(V, c.rotation, c.translation))

        def residuals(q, V=V, target=target):
            return (camera.project_posed(V, q[:3], q[3:]) - target).ravel()

        def jacobian(q, h=1e-6):
            return np.stack([(residuals(q + h * e) - residuals(q - h * e)) / (2 * h)
                             for e in np.eye(6)], 1)

        # start: the same rotation, the depth that gives the face its size in the photo
        z = c.translation[2] / framing.scale * camera.fx / net_camera.fx
        centre = target.mean(0)
        q0 = np.concatenate([c.rotation, [(centre[0] - camera.cx) * z / camera.fx,
                                          (centre[1] - camera.cy) * z / camera.fy, z]])
        q = least_squares_in_box(residuals, jacobian, q0, np.full(6, -np.inf),
                                 np.full(6, np.inf))
        out[b] = lay.join(dataclasses.replace(c, rotation=q[:3], translation=q[3:]))
    return out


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
