"""Synthetic fitting cases with known truth: a random face from the model's prior, rendered
(path traced by default) under real or random lighting over a random background, with exact
and noisy 2D landmarks of the visible landmark vertices.

Pose: yaw in [-45, 45], pitch and roll in [-15, 15] degrees. Lighting: one of the CC0 HDR maps
(turned about the vertical axis at random, scaled to a comparable exposure) or random SH
(ambient plus a random key light) when no map is given. Backgrounds: noise, gradients or
stripes, so that no silhouette is given away by a constant colour; or (`background=
"environment"`) the light's own environment map as the camera sees it, a real scene behind
the face, path traced with the face so that its silhouette blends into it as in a photo.
Appearance: the albedo of the code's beta (`"model"`), or that times random detail outside the
model's albedo space (`"detailed"`, `skin_detail.detailed_albedo`): what a photo shows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..lighting import rotation_y


@dataclass
class Case:
    image: np.ndarray  # (H, W, 3) linear
    code: object  # the true Code
    vertices: np.ndarray  # (N, 3) true model-frame shape
    landmarks: np.ndarray  # (68, 2) exact projections
    noisy_landmarks: np.ndarray  # (68, 2) with Gaussian noise
    confidence: np.ndarray  # (68,) 1 for visible, defined landmarks, else 0
    mask: np.ndarray  # (H, W) face pixels
    light: str


BACKGROUNDS = ("noise", "environment")
APPEARANCES = ("model", "detailed")


def background(rng: np.random.Generator, H: int, W: int) -> np.ndarray:
    kind = rng.integers(3)
    base = rng.uniform(0.02, 0.5, 3)
    if kind == 0:  # coloured noise, slightly blurred
        from scipy.ndimage import gaussian_filter

        n = gaussian_filter(rng.uniform(0, 1, (H, W, 3)), (1.5, 1.5, 0))
        return (base * (0.5 + n)).astype(np.float32)
    j, i = np.meshgrid(np.linspace(0, 1, W), np.linspace(0, 1, H))
    if kind == 1:  # a linear gradient between two colours
        a = rng.uniform(0, 2 * np.pi)
        t = (np.cos(a) * j + np.sin(a) * i)[..., None]
        return (base * (1 - t) + rng.uniform(0.02, 0.5, 3) * t).astype(np.float32)
    f = rng.uniform(4, 16)  # stripes ("texture")
    t = 0.5 + 0.5 * np.sin(2 * np.pi * f * (j + 0.3 * i))[..., None]
    return (base * (0.6 + 0.4 * t)).astype(np.float32)


def random_sh(rng: np.random.Generator) -> np.ndarray:
    """gamma (3, 9): ambient with a random key light, non-negative radiance."""
    g = np.zeros((3, 9))
    g[:, 0] = rng.uniform(2.0, 3.2) * rng.uniform(0.85, 1.15, 3)
    d = rng.normal(size=3)
    d[2] = abs(d[2]) + 0.5  # from the camera's side
    d /= np.linalg.norm(d)
    k = rng.uniform(0.3, 0.8)
    g[:, 1], g[:, 2], g[:, 3] = k * d[1], k * d[2], k * d[0]
    g[:, 4:] = rng.normal(0, 0.03, (3, 5))
    return g


def make_case(model, camera: Camera, rng: np.random.Generator, envmaps=(),
              kind: str = "path", spp: int = 256, id_scale: float = 0.8,
              expression_scale: float = 0.5, landmark_noise_px: float = 2.0,
              background_kind: str = "noise", appearance: str = "model",
              detail_kinds=None, identity: tuple | None = None, head=None) -> Case:
    """`detail_kinds`: which kinds of `skin_detail.DETAIL_KINDS` a "detailed" appearance
    applies (default all). `identity` (alpha, beta) gives the person instead of a random one
    (the frames of one person in a multi-frame corpus); the rest is drawn as always. `head`
    (`data.head.Head` of `model`) renders the whole head around the face (eyes, mouth
    interior, the back of the head); the case, its shape, landmarks and mask stay the face
    model's, and the same seed draws the same person, pose and light with or without it."""
    from ..errors import ConfigError
    from ..integrators import path
    from ..integrators.render import code_under, render_image
    from .images import read_image

    if appearance not in APPEARANCES:
        raise ConfigError(f"unknown appearance {appearance!r}; choose model or detailed")
    if background_kind not in BACKGROUNDS:
        raise ConfigError(f"unknown background {background_kind!r}; choose noise or "
                          "environment")
    lay = model.layout()
    c = lay.default()
    c.alpha, c.delta, c.beta = model.sample(rng, id_scale, expression_scale)
    if identity is not None:
        c.alpha, c.beta = (np.array(v, dtype=np.float64) for v in identity)
    c.rotation = np.radians([rng.uniform(-15, 15), rng.uniform(-45, 45), rng.uniform(-15, 15)])
    c.translation = np.array([rng.uniform(-10, 10), rng.uniform(-10, 10),
                              rng.uniform(560, 640)])
    if len(envmaps):
        f = envmaps[rng.integers(len(envmaps))]
        img = read_image(f)
        lum = img.mean()
        env = path.Environment(image=img * np.float32(0.9 / max(lum, 1e-6)),
                               rotation=rotation_y(rng.uniform(0, 2 * np.pi)))
        light = f"{f.name} rotated"
    else:
        env = path.Environment.from_gamma(random_sh(rng))
        light = "random SH"
    c = code_under(c, env)  # the SH of the light: what a perfect fit can reach
    V = model.shape(c.alpha, c.delta)
    shown = model  # the model whose albedo the image shows
    if appearance == "detailed":
        from .skin_detail import DETAIL_KINDS, detailed_albedo

        true = model.albedo(c.beta)
        kinds = DETAIL_KINDS if detail_kinds is None else detail_kinds
        shown = model.with_albedo(model.albedo_mean + detailed_albedo(model, V, true, rng, kinds)
                                  - true,
                                  model.albedo_basis, model.albedo_sigma,
                                  f"{model.albedo_source} with detail")
    # Point and raster images shade with the code's gamma, already the light's SH: passing
    # the light again would project it onto SH a second time.
    seed = int(rng.integers(1 << 30))
    if head is not None:  # its own stream: the rest of the case is drawn as without it
        shown = head.around(shown, np.random.default_rng(seed + 1))
    if background_kind == "environment":
        mask = render_image(model, c, camera, "raster").sum(-1) > 0  # the face's pixels
        if kind == "path":  # the map behind the face, in the same path-traced image
            image = path.render(path.face_scene(shown, c, camera, env, spp=spp, integrator={
                "type": "path", "max_depth": 8, "hide_emitters": False}), seed=seed)
        else:
            face = render_image(shown, c, camera, kind)
            cover = mask if head is None else face.sum(-1) > 0
            image = np.where(cover[..., None], face, path.environment_image(camera, env))
        image = image.astype(np.float32)
    else:  # noise
        face = render_image(shown, c, camera, kind, env if kind == "path" else None, spp=spp,
                            seed=seed)
        covered = face.sum(-1) > 0
        mask = covered if head is None else \
            render_image(model, c, camera, "raster").sum(-1) > 0
        bg = background(rng, camera.height, camera.width)
        image = np.where(covered[..., None], face, bg).astype(np.float32)
    defined = model.landmarks >= 0
    pts = np.zeros((68, 2))
    pts[defined] = camera.project_posed(V[model.landmarks[defined]], c.rotation,
                                         c.translation)
    visible = _landmarks_visible(model, camera, c, V, defined)
    conf = (defined & visible).astype(np.float64)
    noisy = pts + rng.normal(0, landmark_noise_px, pts.shape)
    return Case(image=image, code=c, vertices=V, landmarks=pts, noisy_landmarks=noisy,
                confidence=conf, mask=mask, light=light)


def _landmarks_visible(model, camera, code, V, defined) -> np.ndarray:
    """z-buffer visibility of the landmark vertices (jaw points behind the cheek drop out)."""
    from ..camera import pose_to_camera
    from ..integrators.render import decoders

    R, t = pose_to_camera(code.rotation, code.translation)
    vis = decoders(model)[1].vertex_visibility(V @ R.T + t)
    out = np.zeros(68, bool)
    out[defined] = vis[model.landmarks[defined]]
    return out
