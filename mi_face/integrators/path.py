"""Mitsuba path-traced ground truth: scene building for a face (or any mesh) and rendering.

A scene is (mesh in the camera's frame, per-vertex albedo, camera, environment). Everything is
expressed in the view frame (x right, y up, z towards the camera), which is the Mitsuba world
frame here: the sensor sits at the origin looking down -z (`Camera.mitsuba_sensor`), the
environment map has an identity `to_world` so that its directions are view-frame directions,
the same frame as the SH lighting of the code (`mi_face.lighting`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..backend import dr, mi
from ..camera import VIEW_FROM_OPENCV, Camera, pose_to_camera
from ..lighting import gamma_to_radiance, sh_to_envmap


@dataclass(frozen=True)
class Environment:
    """An equirectangular radiance map (H, W, 3) and the rotation into the view frame."""

    image: np.ndarray
    rotation: np.ndarray | None = None  # (3, 3) envmap direction -> view-frame direction
    clamped_share: np.ndarray | None = None  # (3,) energy removed when made non-negative

    @classmethod
    def from_gamma(cls, gamma: np.ndarray, height: int = 64, width: int = 128) -> Environment:
        """The environment whose radiance is the code's SH lighting, clamped to >= 0."""
        image, removed = sh_to_envmap(gamma_to_radiance(gamma), height, width)
        return cls(image=image, clamped_share=removed)

    @classmethod
    def from_file(cls, path, rotation: np.ndarray | None = None, scale: float = 1.0):
        from ..data.images import read_image

        return cls(image=read_image(path) * np.float32(scale), rotation=rotation)

    def emitter(self) -> dict:
        to_world = mi.ScalarTransform4f()
        if self.rotation is not None:
            M = np.eye(4)
            M[:3, :3] = self.rotation
            to_world = mi.ScalarTransform4f(M)
        return {"type": "envmap", "bitmap": mi.Bitmap(np.ascontiguousarray(self.image,
                                                                          np.float32)),
                "to_world": to_world}


def mesh(vertices_cv: np.ndarray, triangles: np.ndarray, albedo: np.ndarray,
         normals_cv: np.ndarray | None = None, name: str = "face") -> mi.Mesh:
    """A Mitsuba mesh in the view frame from OpenCV-frame vertices, with per-vertex albedo."""
    V = np.asarray(vertices_cv, dtype=np.float64) @ VIEW_FROM_OPENCV.T
    F = np.asarray(triangles, dtype=np.uint32)
    props = mi.Properties()
    props["bsdf"] = mi.load_dict({"type": "diffuse", "reflectance": {
        "type": "mesh_attribute", "name": "vertex_color"}})
    m = mi.Mesh(name, len(V), len(F), has_vertex_normals=normals_cv is not None, props=props)
    params = mi.traverse(m)
    params["vertex_positions"] = dr.ravel(mi.Point3f(V.T.astype(np.float32)))
    params["faces"] = dr.ravel(mi.Vector3u(F.T))
    if normals_cv is not None:
        N = np.asarray(normals_cv, dtype=np.float64) @ VIEW_FROM_OPENCV.T
        params["vertex_normals"] = dr.ravel(mi.Normal3f(N.T.astype(np.float32)))
    params.update()
    colors = np.clip(np.asarray(albedo, dtype=np.float32), 0.0, 1.0)
    m.add_attribute("vertex_color", 3, dr.ravel(mi.Color3f(colors.T)))
    return m


def face_geometry(model, code):
    """(vertices, normals) in the OpenCV camera frame and the albedo of a model + code."""
    V = model.shape(code.alpha, code.delta)
    R, t = pose_to_camera(code.rotation, code.translation)
    N = model.vertex_normals(V)
    return V @ R.T + t, N @ R.T, model.albedo(code.beta)


def scene_dict(camera: Camera, environment: Environment, meshes: dict, spp: int = 64,
               max_depth: int = 8, integrator: dict | None = None) -> dict:
    """A Mitsuba scene dict: the meshes, an envmap, the matching sensor, a path tracer."""
    return {"type": "scene",
            "integrator": integrator or {"type": "path", "max_depth": max_depth,
                                         "hide_emitters": True},
            "sensor": camera.mitsuba_sensor(spp),
            "emitter": environment.emitter(), **meshes}


def face_scene(model, code, camera: Camera, environment: Environment | None = None,
               spp: int = 64, max_depth: int = 8, integrator: dict | None = None) -> dict:
    """Scene dict of a face model under `environment` (default: the code's SH light)."""
    V, N, albedo = face_geometry(model, code)
    environment = environment or Environment.from_gamma(code.gamma)
    return scene_dict(camera, environment, {"face": mesh(V, model.triangles, albedo, N)},
                      spp=spp, max_depth=max_depth, integrator=integrator)


def environment_image(camera: Camera, environment: Environment, spp: int = 4) -> np.ndarray:
    """(H, W, 3) the environment map itself as the camera sees it (no face in the scene)."""
    return render(scene_dict(camera, environment, {}, spp=spp,
                             integrator={"type": "path", "max_depth": 1,
                                         "hide_emitters": False}))


def render(scene: dict | mi.Scene, spp: int | None = None, seed: int = 0) -> np.ndarray:
    """Render a scene (dict or loaded) to an (H, W, 3) float32 linear image."""
    scene = mi.load_dict(scene) if isinstance(scene, dict) else scene
    img = mi.render(scene, spp=spp, seed=seed) if spp else mi.render(scene, seed=seed)
    return np.array(img, dtype=np.float32)[..., :3]
