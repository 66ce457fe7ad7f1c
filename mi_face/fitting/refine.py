"""Refine: shading-based surface refinement by per-vertex displacements (thesis ch. 4.9).

On top of the Opt result (coarse vertices V^C, albedo, pose, light), displacements D move the
vertices outside the model's span, V^F = V^C + D, minimising

    E_ref(D) = E_photo(D) + w_grad E_grad(D) + w_lap E_lap(D)                 (eq. 4.19)

with the l2,1 photometric term of eq. 4.20 over the visible face vertices, the gradient
alignment term of eq. 4.21 over mesh edges (i, j) with both ends visible,
||(c_i - c_j) - (I(u_i) - I(u_j))||^2, and the Laplacian regulariser of eq. 4.22,
1/N sum_i ||sum_j (d_i - d_j)||^2 (uniform one-ring weights): the terms and the weighted sum
of `losses.energy` with `REFINE_WEIGHTS`, differentiated by reverse-mode AD; D follows Adam
(the thesis uses plain gradient descent, 250 steps; Adam needs no per-model step size).
Displacements are limited to the face area.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..backend import dr, mi
from ..camera import Camera
from ..geometry import edges as mesh_edges
from ..integrators.point import PointIntegrator, PointRender, shade_points
from ..losses import LossWeights, SurfaceTerms, energy, image_tensor

# E_photo + 1.0 E_grad + 0.5 E_lap (per mm^2 of Laplacian; docs/notes/fitting-log.md has the sweep).
REFINE_WEIGHTS = LossWeights(photo=1.0, land=0.0, reg=0.0, grad=1.0, lap=0.5)


@dataclass(frozen=True)
class RefineSettings:
    iterations: int = 100
    learning_rate: float = 0.05  # mm per step (Adam)
    weights: LossWeights = REFINE_WEIGHTS
    max_displacement: float = 5.0  # mm; a safety clamp, not a prior

    def __post_init__(self):
        from ..errors import ConfigError

        if self.iterations < 0:
            raise ConfigError(f"Refine's iterations must be >= 0, got {self.iterations}")
        if not (np.isfinite(self.learning_rate) and self.learning_rate > 0):
            raise ConfigError(f"Refine's learning rate must be a positive number, got "
                              f"{self.learning_rate}")
        if not (np.isfinite(self.max_displacement) and self.max_displacement > 0):
            raise ConfigError(f"Refine's largest displacement must be a positive number of "
                              f"mm, got {self.max_displacement}")


@dataclass
class RefineResult:
    vertices: np.ndarray  # (N, 3) refined model-frame positions
    displacement: np.ndarray  # (N, 3)
    energies: list = field(default_factory=list)
    seconds: float = 0.0


def refine(model, camera: Camera, x: np.ndarray, image: np.ndarray,
           settings: RefineSettings = RefineSettings(), progress=None,
           albedo: np.ndarray | None = None) -> RefineResult:
    """Displacements on top of the code x (see the module docstring), shading with `albedo`
    (N, 3; default the code's: a fit passes its own, with Opt's skin-colour detail)."""
    t0 = time.perf_counter()
    integ = PointIntegrator(model)
    dm, lay = integ.dm, model.layout()
    N = model.n_vertices
    c = lay.split(np.asarray(x, dtype=np.float64))
    VC = model.shape(c.alpha, c.delta).astype(np.float32)
    R = (model.albedo(c.beta) if albedo is None else albedo).astype(np.float32)
    face = model.face_mask
    E = mesh_edges(model.triangles)
    E = E[face[E[:, 0]] & face[E[:, 1]]]
    ei, ej = (mi.UInt32(E[:, k].astype(np.uint32)) for k in range(2))
    movable = mi.Float(np.repeat(face, 3).astype(np.float32))
    target = image_tensor(image)
    xs = mi.Float(np.asarray(x, dtype=np.float32))
    vid = mi.UInt32(np.arange(N, dtype=np.uint32))
    face_mask = mi.Bool(face)
    Vc, Rf = mi.Float(VC.ravel()), mi.Float(R.ravel())
    D = dr.zeros(mi.Float, 3 * N)
    opt = mi.ad.Adam(lr=settings.learning_rate)
    opt["D"] = D
    out = RefineResult(vertices=VC, displacement=np.zeros_like(VC))
    for it in range(settings.iterations):
        d = dr.clip(opt["D"], -settings.max_displacement, settings.max_displacement) * movable
        r = shade_points(Vc + d, Rf, xs, vid, dm.incidence, dm.corners, dm.triangles, camera,
                         lay, 1, N, dm.max_valence, 3 * N, 3 * N)
        r["visible"] = r["visible"] & face_mask
        render = PointRender(**r, vertex_ids=None, batch=1, per_image=N)
        dv = mi.Vector3f(*(dr.gather(mi.Float, d, 3 * vid + k) for k in range(3)))
        e = energy(render, target, settings.weights, surface=SurfaceTerms(dv, (ei, ej)))
        dr.backward(e)
        opt.step()
        out.energies.append(float(e[0]))
        if progress and (it + 1) % max(1, settings.iterations // 5) == 0:
            progress(f"    Refine {it + 1}/{settings.iterations}: energy "
                     f"{out.energies[-1]:.5f}")
    d = np.clip(np.array(opt["D"]), -settings.max_displacement, settings.max_displacement)
    d = (d * np.repeat(face, 3)).reshape(N, 3)
    out.displacement, out.vertices = d, VC + d
    out.seconds = time.perf_counter() - t0
    return out
