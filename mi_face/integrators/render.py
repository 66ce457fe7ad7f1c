"""One entry point for an image of a model + code with any of the three image formations.

    point   MoFA's decoder: shaded, projected vertices (a nearest-point splat for display)
    raster  the same model per pixel with exact visibility (`raster.RasterIntegrator`)
    path    Mitsuba's path tracer: shadows, interreflection, the full environment map

With an environment map, `point` and `raster` use its 3-band SH projection in place of the
code's gamma (what the simplified model can represent of it); `path` uses the map itself.
Without one, all three use the code's SH light (`path` via a clamped SH environment map).
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache

import numpy as np

from ..camera import Camera, pose_to_camera
from ..errors import CodeError, ConfigError
from ..lighting import envmap_to_sh, radiance_to_gamma

INTEGRATORS = ("point", "raster", "path")
MIN_DEPTH_MM = 50.0  # nearer than this to the camera, a face is not a picture of one


def check_renderable(model, code, camera: Camera, parts=("alpha", "delta", "beta")):
    """The code, if it makes a picture of a face: plausible coefficients of `parts`
    (`CodeLayout.check_plausible`), every vertex at least MIN_DEPTH_MM in front of the camera,
    and some of the face inside the image; else one `CodeError` saying which."""
    code = model.layout().check_plausible(code, parts=parts)
    V = model.shape(code.alpha, code.delta)
    R, t = pose_to_camera(code.rotation, code.translation)
    z = (V @ R.T + t)[:, 2]
    if z.max() <= 0:
        raise CodeError(f"the face is behind the camera (translation z = "
                        f"{code.translation[2]:.4g} mm)")
    if z.min() < MIN_DEPTH_MM:
        raise CodeError(f"the face reaches {z.min():.4g} mm from the camera, nearer than "
                        f"{MIN_DEPTH_MM:g} mm (translation z = {code.translation[2]:.4g} mm)")
    # Some vertex must face the camera inside the image, as the point integrator sees it
    # (front-facing by the model's vertex normals): a face turned away renders black.
    P, n = V @ R.T + t, model.vertex_normals(V) @ R.T
    uv = camera.project(P)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & \
        (uv[:, 1] < camera.height)
    if not inside.any():
        raise CodeError("the face lies outside the image (check the code's translation and "
                        "rotation)")
    if not (inside & (np.einsum("ij,ij->i", n, P) < 0)).any():
        raise CodeError("the face is turned away from the camera (no vertex inside the image "
                        "faces it; check the code's rotation)")
    return code


def code_under(code, environment):
    """The code with its gamma replaced by the environment's SH (unchanged without one)."""
    if environment is None:
        return code
    return dataclasses.replace(code, gamma=radiance_to_gamma(
        envmap_to_sh(environment.image, environment.rotation)))


def render_image(model, code, camera: Camera, integrator: str = "path", environment=None,
                 spp: int = 64, max_depth: int = 8, seed: int = 0) -> np.ndarray:
    """(H, W, 3) float32 linear radiance, background 0."""
    if integrator not in INTEGRATORS:
        raise ConfigError(f"unknown integrator {integrator!r}; choose one of "
                          f"{', '.join(INTEGRATORS)}")
    if integrator == "path":
        from . import path

        return path.render(path.face_scene(model, code, camera, environment, spp=spp,
                                           max_depth=max_depth), seed=seed)
    return _decoded_image(model, code_under(code, environment), camera, integrator)


def render_fitted(model, x: np.ndarray, vertices: np.ndarray, camera: Camera,
                  integrator: str = "raster", albedo: np.ndarray | None = None) -> np.ndarray:
    """(H, W, 3) image of a fitted face: the code x's pose and light on `vertices` (N, 3),
    e.g. Refine's displaced vertices, which no code of the model reaches, with `albedo`
    (N, 3; default the code's, e.g. a fit's with Opt's skin-colour detail)."""
    c = model.layout().split(x)
    offset = None if albedo is None else np.asarray(albedo) - model.albedo(c.beta)
    return _decoded_image(model, c, camera, integrator, vertices, offset)


def _decoded_image(model, code, camera: Camera, integrator: str, vertices=None,
                   albedo_offset=None) -> np.ndarray:
    """The point or raster image of a code; `vertices` (N, 3) replace its shape and
    `albedo_offset` (N, 3) is added to its albedo."""
    from ..backend import device_array, dr, mi
    from .point import code_tensor, splat

    point, raster = decoders(model)
    x = code_tensor(model.layout(), code)
    extra = {"vertices": None if vertices is None else
             device_array(mi.Float, np.asarray(vertices, np.float32).ravel()),
             "albedo_offset": None if albedo_offset is None else
             device_array(mi.Float, np.asarray(albedo_offset, np.float32).ravel())}
    if integrator == "point":
        # Points wide enough to close the gaps between projected neighbours, no wider.
        V = model.mean_shape if vertices is None else vertices
        edge = np.median(np.linalg.norm(V[model.triangles[:, 0]] - V[model.triangles[:, 1]],
                                        axis=1))
        spacing = camera.fx * edge / max(float(code.translation[2]), 1e-3)
        radius = int(np.clip(np.round(spacing / 2), 0, 8))
        return splat(point.render(x, camera, **extra), camera, radius=radius)[0]
    out = raster.render(x, camera, **extra)
    dr.eval(out.image)
    return np.array(out.image, dtype=np.float32)[0]


@lru_cache(maxsize=2)
def decoders(model):
    """(PointIntegrator, RasterIntegrator) of a model, made once per model (FaceModel hashes
    by identity): each holds the model on the device and the raster one a Mitsuba scene, about
    0.1 s to build, which a batch of fits would otherwise pay for every image it writes."""
    from .point import PointIntegrator
    from .raster import RasterIntegrator

    point = PointIntegrator(model)
    return point, RasterIntegrator(model, point)
