"""The `sh_lambertian` Mitsuba plugin: environment projection, agreement with `path`,
differentiability through mi.render, and bad parameters."""

import numpy as np
import pytest

from mi_face import lighting
from mi_face.backend import dr, mi
from mi_face.camera import Camera
from mi_face.integrators import sh_plugin
from mi_face.integrators.path import Environment

CAM = Camera.from_fov(48, 48, 30)
RHO = [0.5, 0.4, 0.3]


def gamma():
    g = np.zeros((3, 9))
    g[:, 0], g[:, 2], g[:, 3], g[:, 4] = 2.0, 0.6, -0.3, 0.1
    return g


def sphere_scene(integrator, env):
    return {"type": "scene", "integrator": integrator, "sensor": CAM.mitsuba_sensor(16),
            "emitter": env.emitter(),
            "s": {"type": "sphere", "center": [0, 0, -300], "radius": 50,
                  "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": RHO}}}}


def test_environment_projection_recovers_the_sh_of_a_nonnegative_map():
    env = Environment.from_gamma(gamma(), 128, 256)
    assert np.all(env.clamped_share == 0)
    scene = mi.load_dict(sphere_scene({"type": sh_plugin.NAME}, env))
    L = sh_plugin.environment_sh(scene)
    assert np.abs(L - lighting.gamma_to_radiance(gamma())).max() < 5e-3  # map discretisation


def test_agrees_with_path_tracing_without_occlusion():
    env = Environment.from_gamma(gamma(), 64, 128)
    simple = np.array(mi.render(mi.load_dict(sphere_scene(
        {"type": sh_plugin.NAME, "hide_emitters": True}, env)), spp=4))[..., :3]
    truth = np.array(mi.render(mi.load_dict(sphere_scene(
        {"type": "path", "hide_emitters": True}, env)), spp=512))[..., :3]
    mask = truth.sum(-1) > 0
    ratio = simple[mask].mean(0) / truth[mask].mean(0)
    assert np.allclose(ratio, 1, atol=0.01), ratio


def test_differentiable_with_respect_to_the_sh_radiance():
    L = lighting.gamma_to_radiance(gamma()).ravel()
    env = Environment.from_gamma(gamma(), 32, 64)
    scene = mi.load_dict(sphere_scene({"type": sh_plugin.NAME, "hide_emitters": True,
                                       "radiance_sh": " ".join(map(str, L))}, env))
    params = mi.traverse(scene)
    key = "integrator.radiance_sh"
    dr.enable_grad(params[key])
    params.update()
    img = mi.render(scene, params, spp=16, seed=0)
    dr.backward(dr.sum(img.array))
    g = np.array(dr.grad(params[key]))
    # The image is linear in L: the gradient equals the image of each unit coefficient (up to
    # pixel-sampling noise: the backward pass draws its own samples).
    k = 9 + 2  # green, Y10
    e = np.zeros(27)
    e[k] = 1.0
    params[key] = mi.Float(e.astype(np.float32))
    params.update()
    unit = float(dr.sum(mi.render(scene, params, spp=16, seed=0).array)[0])
    assert g[k] == pytest.approx(unit, rel=1e-2)


def test_bad_radiance_values_are_refused():
    with pytest.raises(Exception, match="27 finite values"):
        mi.load_dict({"type": sh_plugin.NAME, "radiance_sh": "1 2 3"})


def test_one_integrator_follows_each_scenes_environment():
    """Reused on a second scene, the plugin shades with that scene's light, not the first's."""
    integrator = mi.load_dict({"type": sh_plugin.NAME})
    bright, dim = gamma(), 0.25 * gamma()
    images = []
    for g in (bright, dim, bright):
        scene = mi.load_dict(sphere_scene({"type": "path"}, Environment.from_gamma(g, 32, 64)))
        images.append(np.array(mi.render(scene, integrator=integrator, spp=4)))
    centre = [img[24, 24].mean() for img in images]
    assert centre[1] == pytest.approx(0.25 * centre[0], rel=0.02)
    assert centre[2] == pytest.approx(centre[0], rel=1e-4)
