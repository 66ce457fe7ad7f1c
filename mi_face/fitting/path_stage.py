"""The path-traced stage: analysis-by-synthesis with Mitsuba's differentiable path tracing.

After Opt, the face is rendered as the photo was made: the mesh of the code in a Mitsuba scene,
a diffuse BSDF with the fitted per-vertex albedo, lit by the code's SH light shown to Mitsuba
as a small environment map (clamped at 0), path traced with `direct_projective` (direct light
and the face's own shadows; `prb_projective` adds interreflection). The unknowns are the whole
code (identity, expression, albedo, pose, light), started at Opt's; Adam follows the gradient of

    E = w_photo E_photo^img + w_reg E_reg + w_land E_land                      (eq. 4.7)

`losses.image_energy`: the l2,1 photometric term over the pixels of the rendered image
(`losses.photometric_image`) in place of Opt's per-vertex one, with Opt's weights, its prior
and its landmark term (the landmark stage's slid contour and the dense points). Mitsuba
differentiates the image with respect to its scene parameters (vertex positions, vertex
colours, the map's texels); the chain rule to the code runs through the pose, the basis
products and the SH-to-map projection in Dr.Jit (`PathEnergy.__call__`). The integrator's
boundary passes (the gradients of visibility discontinuities by projective sampling,
`boundary_spp`) are off by default: on the benchmark they moved the shape away from the truth
and disagreed with finite differences, where the interior gradient agrees with them
(docs/notes/fitting-log.md, "The path-traced stage").

The photometric term sees only the face: the pixels where a camera ray from the starting fit
hits its face area, eroded by `erode_px`, so that the silhouette against a background the model
does not render never pulls the shape; robust Cauchy weights per pixel (`fitting.robust`, the
scale re-estimated from the render's residuals every `robust_every` iterations and held in
between) keep the eyes, brows and highlights from pulling it either. The render runs at most at
`max_size` pixels (a larger photo is averaged down by an integer factor). The stage stops at
its time budget (`seconds`, counted from the end of the first iteration, which compiles the
kernels) or after `iterations`. Several images of one person share identity and albedo, as in
Opt. docs/notes/fitting-log.md ("The path-traced stage") has what it costs and gains.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..backend import device_array, dr, mi
from ..camera import VIEW_FROM_OPENCV, Camera
from ..errors import ConfigError
from ..integrators import path
from ..integrators.device_model import basis_product
from ..integrators.point import PointIntegrator, camera_frame
from ..lighting import GAMMA_PER_RADIANCE, envmap_directions, sh_basis_np
from ..losses import LandmarkTargets, LossWeights, image_energy, image_tensor, photometric_image
from .adam import LEARNING_RATES
from .problem import OPT_WEIGHTS, Observation, landmark_lanes_args
from .robust import robust_lane_weights

INTEGRATORS = ("direct_projective", "prb_projective")
# What the stage changes: every part of the code (Opt's "all").
PARTS = ("alpha", "delta", "beta", "rotation", "translation", "gamma")
SHARED = ("alpha", "beta")  # one person: identity and albedo shared between images


@dataclass(frozen=True)
class PathSettings:
    seconds: float = 60.0  # time budget per fit, after the first (compiling) iteration
    iterations: int = 40  # at most
    spp: int = 4  # samples per pixel and iteration (a fresh seed each), image and gradient
    boundary_spp: int = 0  # of the visibility discontinuities' gradient (sppp, sppi); off

    integrator: str = "direct_projective"
    max_depth: int = 3  # prb_projective only: paths of up to 2 bounces
    max_size: int = 256  # px: a larger image renders averaged down by an integer factor
    light_size: tuple = (16, 32)  # the texels (H, W) of the map that shows the SH light
    step: float = 0.5  # Adam's step in units of Opt's Adam learning rates (adam.py)
    robust: bool = True
    robust_every: int = 10  # iterations between re-estimates of the robust weights
    erode_px: int = 2
    weights: LossWeights = OPT_WEIGHTS

    def __post_init__(self):
        if self.integrator not in INTEGRATORS:
            raise ConfigError(f"the path stage's integrator must be one of "
                              f"{', '.join(INTEGRATORS)}, got {self.integrator!r}")
        if not (math.isfinite(self.seconds) and self.seconds > 0) or self.iterations < 1:
            raise ConfigError(f"the path stage needs a positive time budget and iteration "
                              f"count, got {self.seconds} s and {self.iterations}")
        if self.spp < 1 or self.boundary_spp < 0 or self.max_size < 16:
            raise ConfigError(f"the path stage needs spp >= 1, boundary_spp >= 0 and "
                              f"max_size >= 16, got {self.spp}, {self.boundary_spp} and "
                              f"{self.max_size}")


@dataclass
class PathResult:
    x: np.ndarray  # (B, size) codes
    albedo: list  # per image (N, 3): the code's albedo plus the detail the stage started with
    energies: list = field(default_factory=list)
    iterations: int = 0
    seconds: float = 0.0
    resolution: tuple = (0, 0)  # (width, height) rendered


def _downscale(camera: Camera, image: np.ndarray, max_size: int) -> tuple[Camera, np.ndarray]:
    """The camera and image at an integer reduction f that brings both sides to at most
    `max_size` (box average over f x f pixels; the image is cropped to a multiple of f)."""
    f = max(1, math.ceil(max(camera.width, camera.height) / max_size))
    if f == 1:
        return camera, image
    w, h = camera.width // f, camera.height // f
    small = image[:h * f, :w * f].reshape(h, f, w, f, 3).mean((1, 3))
    cam = Camera(w, h, camera.fx / f, camera.fy / f, camera.cx / f, camera.cy / f)
    return cam, small.astype(np.float32)


def face_pixels(model, camera: Camera, vertices_cv: np.ndarray, erode_px: int) -> np.ndarray:
    """(H, W) bool: pixels whose centre ray hits a face-area triangle of the mesh (OpenCV
    camera-frame vertices), eroded by `erode_px` (Mitsuba ray casts)."""
    from scipy.ndimage import binary_erosion

    m = path.mesh(vertices_cv, model.triangles, np.zeros_like(vertices_cv))
    scene = mi.load_dict({"type": "scene", "face": m})
    j, i = np.meshgrid(np.arange(camera.width) + 0.5, np.arange(camera.height) + 0.5)
    d = np.stack([(j - camera.cx) / camera.fx, (i - camera.cy) / camera.fy,
                  np.ones_like(j)], -1).reshape(-1, 3) @ VIEW_FROM_OPENCV.T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    ray = mi.Ray3f(mi.Point3f(0.0), mi.Vector3f(d.T.astype(np.float32)))
    si = scene.ray_intersect(ray)
    hit = np.array(si.is_valid())
    prim = np.array(si.prim_index).astype(np.int64)
    face_tri = np.asarray(model.face_mask)[np.asarray(model.triangles)].all(1)
    mask = hit & face_tri[np.where(hit, prim, 0)]
    mask = mask.reshape(camera.height, camera.width)
    return binary_erosion(mask, iterations=erode_px) if erode_px else mask


class _EnvironmentOfSH:
    """The code's SH light as a view-frame environment map for Mitsuba: per texel and channel
    max(0, sum_i L_ci Y_i(d)), L = gamma / (A_l / pi) the radiance SH of the code's gamma
    (`lighting.gamma_to_radiance`), laid out as Mitsuba's envmap `data` (H, W + 2, 3: a
    wrapped column on either side)."""

    def __init__(self, size: tuple):
        H, W = size
        d, _ = envmap_directions(H, W)
        d = np.concatenate([d[:, -1:], d, d[:, :1]], 1)  # the wrapped columns
        self.shape = (H, W + 2, 3)
        self.Y = [mi.Float(y.astype(np.float32).ravel())
                  for y in np.moveaxis(sh_basis_np(d), -1, 0)]

    def data(self, x: mi.Float, image: int, layout) -> mi.Float:
        """The flat `data` (H * (W + 2) * 3,) of image `image`'s light in the flat codes x."""
        g0 = image * layout.size + layout.slices()["gamma"].start
        per_radiance = 1.0 / GAMMA_PER_RADIANCE
        channels = []
        for c in range(3):
            L = [dr.gather(mi.Float, x, dr.full(mi.UInt32, g0 + c * 9 + i, 1))
                 * float(per_radiance[i]) for i in range(9)]
            channels.append(dr.maximum(sum(L[i] * self.Y[i] for i in range(9)), 0.0))
        return dr.ravel(mi.Color3f(*channels))  # texel-major, as Mitsuba's `data`


class PathEnergy:
    """The stage's energy for B images of one person: built once (scenes, masks, landmark
    targets), evaluated per iteration by `__call__`."""

    def __init__(self, model, camera: Camera, X: np.ndarray, observations: list[Observation],
                 albedo: list, settings: PathSettings):
        self.settings, self.layout = settings, model.layout()
        lay = self.layout
        self.B = B = len(X)
        self.images = []
        for obs in observations:
            cam, img = _downscale(camera, np.asarray(obs.image, np.float32), settings.max_size)
            self.images.append(img)
        self.camera = cam
        f = camera.width / cam.width  # landmarks are in the photo's pixels, the render in cam's
        self.integrator = PointIntegrator(model)

        # The landmark term's lanes: each image's landmark vertices (J, confidence 0 pads;
        # `energy.LaneSampler` shares one set of landmark vertices across a batch, and each
        # image here has its own slid contour).
        args = [landmark_lanes_args(model, o, settings.weights, camera, x)
                for o, x in zip(observations, X, strict=True)]
        used = [np.flatnonzero(a[0] >= 0) if a else np.zeros(0, np.int64) for a in args]
        self.J = J = max(len(u) for u in used)
        self.lanes = np.zeros((B, J), np.int64)
        uv, conf = np.zeros((B, J, 2), np.float32), np.zeros((B, J), np.float32)
        for b, (a, u) in enumerate(zip(args, used, strict=True)):
            if len(u):
                self.lanes[b, :len(u)] = a[0][u]
                uv[b, :len(u)] = a[1][0, u] / f
                conf[b, :len(u)] = a[2][0, u]
        self.targets = None if J == 0 else LandmarkTargets.from_arrays(
            uv, conf, np.arange(B)[:, None] * J + np.arange(J))

        base = [model.albedo(lay.split(x).beta) for x in X]
        # Opt's skin-colour detail beyond the code's albedo modes, kept as it is
        self.detail = [(a - r).astype(np.float32) for a, r in zip(albedo, base, strict=True)]
        self._detail = [device_array(mi.Float, d) for d in self.detail]
        self.light = _EnvironmentOfSH(settings.light_size)
        # No guiding of the boundary samples: the default octree guiding rebuilt its grid
        # every iteration, 14 s of a 120 px iteration on 2 cores. One boundary sample per
        # pixel: the boundary passes cost 0.9 s of a 240 px iteration at 4 spp, 0.25 s at 1
        # (measured).
        integrator = {"type": settings.integrator, "guiding": "none", "hide_emitters": True,
                      "sppc": settings.spp, "sppp": settings.boundary_spp,
                      "sppi": settings.boundary_spp}
        if settings.integrator == "prb_projective":
            integrator["max_depth"] = settings.max_depth
        film = {"type": "hdrfilm", "pixel_format": "rgb", "rfilter": {"type": "box"},
                "sample_border": True}
        self.scenes, self.params, self.masks, self.targets_img = [], [], [], []
        for b, x in enumerate(X):
            V, normals, _ = path.face_geometry(model, lay.split(x))
            sd = path.scene_dict(cam, path.Environment.from_gamma(lay.split(x).gamma,
                                                                  *settings.light_size),
                                 {"face": path.mesh(V, model.triangles, albedo[b], normals)},
                                 spp=settings.spp, integrator=integrator)
            sd["sensor"] = cam.mitsuba_sensor(settings.spp, film=film)
            self.scenes.append(mi.load_dict(sd))
            self.params.append(mi.traverse(self.scenes[-1]))
            mask = face_pixels(model, cam, V, settings.erode_px)
            if not mask.any():
                raise ConfigError(f"image {b + 1}: the fitted face covers no pixel of the "
                                  f"{cam.width}x{cam.height} render; the path stage has "
                                  "nothing to fit")
            self.masks.append(mask.ravel())
            self.targets_img.append(image_tensor(self.images[b]))
        self.pixel_weights = [device_array(mi.Float, m) for m in self.masks]

    def __call__(self, x: mi.TensorXf, seed: int):
        """(energy, objective, images) at the codes x (B, size): `energy` (1,) its value,
        `objective` what to differentiate (its gradient is the energy's), `images` the
        renders (detached)."""
        w, lay = self.settings.weights, self.layout
        photo, chain, images = mi.Float(0.0), mi.Float(0.0), []
        V, meshes = _meshes(self.integrator.dm, x, lay, self.B)
        for b, (P, R) in enumerate(meshes):
            # Mitsuba differentiates its own parameters as leaves; the chain rule down to the
            # code follows in one more pass (`chain`: sum q . dE/dq, whose gradient is the
            # code's). With the code's graph behind the mesh every backward pass of the
            # projective integrator re-traversed it: about 2 s instead of 0.15 s (measured).
            q = [dr.ravel(mi.Point3f(P.x, -P.y, -P.z)),  # OpenCV -> view frame
                 dr.clip(dr.ravel(R) + self._detail[b], 0.0, 1.0),
                 self.light.data(x.array, b, lay)]
            leaves = [dr.detach(v) for v in q]
            dr.enable_grad(*leaves)
            params = self.params[b]
            params["face.vertex_positions"] = leaves[0]
            params["face.vertex_color"] = leaves[1]
            params["emitter.data"] = mi.TensorXf(leaves[2], self.light.shape)
            params.update()
            # spp=0: the integrator's own sample counts (a given spp would override all three)
            img = mi.render(self.scenes[b], params, spp=0, seed=seed * self.B + b)
            images.append(dr.detach(img))
            e_img = photometric_image(img, self.targets_img[b], self.pixel_weights[b], w.eps)
            dr.backward(e_img)
            photo += dr.detach(e_img)
            chain += sum(dr.sum(v * dr.grad(leaf)) for v, leaf in zip(q, leaves, strict=True))
        # the landmark lanes of the same vertices (their basis product is not done twice)
        render = self.integrator.render(x, self.camera, vertex_ids=self.lanes, vertices=V) \
            if self.J else None
        e = image_energy(photo, render, w, code=(x, lay), landmark_targets=self.targets,
                         width=self.camera.width)
        return e, e + w.photo * chain, images

    def reweight(self, images: list) -> None:
        """Robust Cauchy weights per pixel from the residuals of these renders, held until
        the next call (`fitting.robust`)."""
        for b, img in enumerate(images):
            r = np.array(img).reshape(-1, 3) - self.images[b].reshape(-1, 3)
            w = robust_lane_weights(r, self.masks[b])
            self.pixel_weights[b] = device_array(mi.Float, w * self.masks[b])


def fit_path(model, camera: Camera, X: np.ndarray, observations: list[Observation],
             albedo: list, settings: PathSettings = PathSettings(),
             progress=None) -> PathResult:
    """Path-traced analysis-by-synthesis from the codes X (B, size) (see the module
    docstring); `albedo` per image (N, 3) is the fit's albedo so far (Opt's with its
    skin-colour detail): the detail beyond the code's albedo modes is kept as it is."""
    t_start = time.perf_counter()
    lay = model.layout()
    s = lay.slices()
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    B, size = len(X), lay.size
    energy = PathEnergy(model, camera, X, observations, albedo, settings)

    # x = x0 + scale z: Adam moves each entry about `step` of Opt's Adam learning rate per
    # iteration. Several images of one person share one z for identity and albedo.
    scale = np.zeros(size)
    for p in PARTS:
        scale[s[p]] = LEARNING_RATES[p] * settings.step
    shared = np.zeros(size, bool)
    for p in SHARED:
        shared[s[p]] = B > 1
    per_image = mi.Float(np.tile(scale * ~shared, B).astype(np.float32))
    common = mi.Float((scale * shared).astype(np.float32))
    x0 = mi.Float(X.astype(np.float32).ravel())
    col = dr.arange(mi.UInt32, B * size) % size

    # Blendshape weights stay in [0, 1], as in Opt: bounds on z where x0 + scale z is one.
    bounds = None
    if model.expression_kind == "blendshape":
        lo, hi = np.full((B, size), -np.inf), np.full((B, size), np.inf)
        d = s["delta"]
        lo[:, d], hi[:, d] = -X[:, d] / scale[d], (1.0 - X[:, d]) / scale[d]
        bounds = tuple(mi.Float(v.astype(np.float32).ravel()) for v in (lo, hi))
    opt = mi.ad.Adam(lr=1.0)
    opt["z"] = dr.zeros(mi.Float, B * size)
    opt["c"] = dr.zeros(mi.Float, size)
    out = PathResult(x=X.copy(), albedo=list(albedo),
                     resolution=(energy.camera.width, energy.camera.height))
    deadline, it = None, 0
    while it < settings.iterations:
        x = mi.TensorXf(x0 + per_image * opt["z"] + dr.gather(mi.Float, common * opt["c"], col),
                        (B, size))
        e, objective, images = energy(x, it)
        dr.backward(objective)
        out.energies.append(float(e[0]))
        if not math.isfinite(out.energies[-1]):
            raise ConfigError("the path stage's energy is not finite; check the image")
        opt.step()
        if bounds is not None:
            opt["z"] = dr.clip(opt["z"], *bounds)
        it += 1
        if settings.robust and it % settings.robust_every == 1:
            energy.reweight(images)
        now = time.perf_counter()
        if deadline is None:
            deadline = now + settings.seconds
        if progress and it % 25 == 0:
            progress(f"    path {it}: energy {out.energies[-1]:.5f}")
        if now >= deadline:
            break
    z = np.array(opt["z"], dtype=np.float64).reshape(B, size)
    c = np.array(opt["c"], dtype=np.float64)
    Xn = X + (scale * ~shared) * z + (scale * shared) * c
    for b in range(B):
        out.albedo[b] = model.albedo(lay.split(Xn[b]).beta) + energy.detail[b]
    out.x, out.iterations = Xn, it
    out.seconds = time.perf_counter() - t_start
    return out


def _meshes(dm, x: mi.TensorXf, layout, B: int) -> tuple[mi.Float, list]:
    """The model-frame vertices of the codes x (B, size) (flat, as `PointIntegrator.render`
    takes them) and per image its vertices in the OpenCV camera frame (mi.Point3f, N) and
    their albedo (mi.Color3f, N), differentiable in x."""
    s, N = layout.slices(), dm.n_vertices
    V = basis_product(x, s["alpha"].start, dm.shape_basis, dm.shape_mean).array \
        if dm.n_id + dm.n_exp else dm.shape_mean.array
    A = basis_product(x, s["beta"].start, dm.albedo_basis, dm.albedo_mean).array \
        if dm.n_alb else dm.albedo_mean.array
    i = dr.arange(mi.UInt32, N)
    meshes = []
    for b in range(B):
        rv = b * 3 * N if dr.width(V) > 3 * N else 0
        ra = b * 3 * N if dr.width(A) > 3 * N else 0
        v = mi.Vector3f(*(dr.gather(mi.Float, V, rv + 3 * i + k) for k in range(3)))
        a = mi.Color3f(*(dr.gather(mi.Float, A, ra + 3 * i + k) for k in range(3)))
        meshes.append((camera_frame(v, x.array, layout, B, dr.full(mi.UInt32, b, N)), a))
    return V, meshes
