"""`sh_lambertian`: the simplified image formation as a Mitsuba integrator plugin.

Any Mitsuba scene renders with it next to `path`: one primary ray per sample, the diffuse
reflectance of the hit BSDF (`eval_diffuse_reflectance`, so `mesh_attribute` vertex colours
work), the interpolated shading normal, and irradiance from 3-band SH radiance,

    L = rho E(n) / pi,   E(n) = Ramamoorthi-Hanrahan irradiance of radiance SH L_lm,

i.e. no shadows, no interreflection and a band-limited light: exactly the assumptions whose
cost the validation study measures. The SH radiance is a parameter (27 values, channel-major
R, G, B x 9, world frame) given as `radiance_sh` (a comma-separated string), or projected from
the environment emitter of the scene being rendered (projected once per emitter: the same
integrator on another scene projects that scene's light). A given `radiance_sh` is exposed
to `mi.traverse` as differentiable, and the plugin is differentiable through
`mi.render(scene, params=...)`.

    import mi_face.integrators.sh_plugin  # registers the plugin
    scene = mi.load_dict({..., "integrator": {"type": "sh_lambertian"}})
"""

from __future__ import annotations

import numpy as np

from ..backend import dr, mi
from ..lighting import GAMMA_PER_RADIANCE, sh_basis, sh_basis_np

NAME = "sh_lambertian"


def _shading(L: mi.Float, n: mi.Vector3f, channel: int) -> mi.Float:
    """E(n) / pi for channel c of the flat SH radiance L (27): sum_lm (A_l / pi) L_lm Y_lm(n)."""
    Y = sh_basis(n.x, n.y, n.z)
    return sum(float(GAMMA_PER_RADIANCE[i]) * dr.gather(mi.Float, L, channel * 9 + i) * Y[i]
               for i in range(9))


def environment_sh(scene: mi.Scene, n_theta: int = 64) -> np.ndarray:
    """(3, 9) radiance SH of the scene's environment emitter (zero without one), by
    quadrature over an equal-angle grid of directions with solid-angle weights."""
    env = scene.environment()
    if env is None:
        return np.zeros((3, 9))
    n_phi = 2 * n_theta
    theta = (np.arange(n_theta) + 0.5) * np.pi / n_theta
    phi = (np.arange(n_phi) + 0.5) * 2 * np.pi / n_phi
    T, P = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    weight = (np.sin(T) * (np.pi / n_theta) * (2 * np.pi / n_phi)).ravel()
    si = dr.zeros(mi.SurfaceInteraction3f, len(d))
    # An environment emitter is evaluated for the direction *from which* light arrives:
    # si.wi points away from the scene, towards the environment.
    si.wi = mi.Vector3f(-d.T.astype(np.float32))
    radiance = np.array(env.eval(si)).T  # (M, 3)
    Y = sh_basis_np(d)  # (M, 9)
    return (radiance * weight[:, None]).T @ Y


class SHLambertianIntegrator(mi.SamplingIntegrator):
    """See the module docstring."""

    def __init__(self, props: mi.Properties):
        super().__init__(props)
        self.hide_emitters = props.get("hide_emitters", False)
        text = props.get("radiance_sh", "")
        self.radiance_sh = None
        if text:
            values = np.array([float(v) for v in str(text).replace(",", " ").split()])
            if values.size != 27 or not np.all(np.isfinite(values)):
                raise ValueError(f"{NAME}: radiance_sh needs 27 finite values, got "
                                 f"{values.size}")
            self.radiance_sh = mi.Float(values.astype(np.float32))
        # (emitter, its SH): the projection of the last environment rendered. The reference
        # keeps the emitter alive, so `is` cannot mistake a new emitter for a freed one.
        self._projected = (None, None)

    def traverse(self, callback):
        if self.radiance_sh is not None:
            callback.put("radiance_sh", self.radiance_sh, mi.ParamFlags.Differentiable)

    def parameters_changed(self, keys=None):
        pass

    def _lighting(self, scene: mi.Scene) -> mi.Float:
        """The given SH, else the projection of this scene's environment."""
        if self.radiance_sh is not None:
            return self.radiance_sh
        env = scene.environment()
        emitter, sh = self._projected
        if sh is None or emitter is not env:
            sh = mi.Float(environment_sh(scene).ravel().astype(np.float32))
            self._projected = (env, sh)
        return sh

    def sample(self, scene, sampler, ray, medium=None, active=True):
        L_sh = self._lighting(scene)
        si = scene.ray_intersect(mi.Ray3f(ray), ray_flags=mi.RayFlags.All, coherent=True,
                                 active=active)
        hit = active & si.is_valid()
        bsdf = si.bsdf(ray)
        rho = bsdf.eval_diffuse_reflectance(si, hit)
        n = si.sh_frame.n
        front = hit & (si.wi.z > 0)  # one-sided, as Mitsuba's diffuse BSDF
        shade = mi.Color3f(*(_shading(L_sh, n, c) for c in range(3)))
        result = dr.select(front, rho * shade, 0.0)
        if not self.hide_emitters and scene.environment() is not None:
            background = scene.environment().eval(si, active & ~si.is_valid())
            result = dr.select(si.is_valid(), result, background)
        return mi.Spectrum(result), hit, []

    def to_string(self):
        return f"SHLambertianIntegrator[hide_emitters={self.hide_emitters}]"


def register() -> None:
    """Register `sh_lambertian` with Mitsuba (idempotent; done on import)."""
    mi.register_integrator(NAME, lambda props: SHLambertianIntegrator(props))


register()
