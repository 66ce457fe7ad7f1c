"""The fitting pipeline: landmarks -> Opt (pose, then all) -> path -> Refine, and its outputs.

`Fitter(model, camera).fit(observations, settings)` runs the stages on one or several images
of one person (identity and albedo shared between images, expression, pose and light per
image) and returns the codes, the final vertices, the landmark vertices and a per-stage log;
a Fitter keeps its Gauss-Newton solvers (device arrays, compiled kernels) for the next call,
so a batch of images pays for them once. `fit(...)` is the one-call form. The caller's
observations are never modified. `write_outputs` writes what `mi-face fit` promises (meshes,
code JSON, point and raster renders, an overlay on the input, fit.json), each file atomically.

Opt always uses the observations' landmarks when they have them: after the landmark stage with
its slid contour, without it (an encoder's start, `--stages opt`) with the model's landmark
vertices, the jaw slid at the starting pose.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import ConfigError, LandmarkError
from ..losses import LossWeights
from .path_stage import PathSettings
from .problem import OPT_WEIGHTS, STAGES, Observation, opt_parts
from .refine import RefineSettings, refine

STAGE_NAMES = ("landmarks", "opt", "path", "refine")
# Refine is not a default stage: on every path-traced benchmark it changes the shape by a few
# hundredths of a millimetre, and where the skin has colour detail it carves that detail into
# the surface, worse than Opt's shape on 40-70 % of the cases (docs/fitting.md).
DEFAULT_STAGES = ("landmarks", "opt")
VISIBILITY = ("off", "camera", "shadows", "bounce")


@dataclass(frozen=True)
class FitSettings:
    stages: tuple = DEFAULT_STAGES
    pose_iterations: int = 2
    opt_iterations: int = 5
    optimizer: str = "gn"  # "gn" (Gauss-Newton / LM) or "adam"
    adam_iterations: int = 200
    samples: int | None = 2000
    weights: LossWeights = OPT_WEIGHTS
    refine: RefineSettings = RefineSettings()
    path: PathSettings = PathSettings()  # the path-traced stage (fitting/path_stage.py)
    # the 68 landmarks' detection noise: the landmark stage's MAP weights, and Opt's and the
    # path stage's landmark confidences (problem.OPT_SIGMA_PX)
    sigma_px: float = 2.0
    opt_parts: tuple = STAGES["all"]  # the code parts Opt's full steps change
    # What Opt's decoder knows of occlusion (integrators/transfer.py): "off" (backface
    # culling), "camera" (+ a ray-cast camera visibility), "shadows" (+ the face's own
    # shadows), "bounce" (+ one bounce of the light the face reflects onto itself)
    visibility: str = "shadows"
    # Cauchy weights on Opt's photometric residuals, scale estimated per image (fitting/robust.py)
    robust: bool = True
    # Opt's photometric residuals weighed by each lane's view cosine (losses.foreshortening)
    foreshortening: bool = False
    # Smooth skin-colour detail Opt may add to the albedo: K manifold harmonics of the face
    # area as melanin and blood changes (model.albedo.detail_basis); 0 = the albedo modes only.
    # 24: the best balance measured between faces with skin detail and without (docs/fitting.md)
    albedo_detail: int = 24
    # The scale (px) of the image gradient in Opt's Jacobian (fitting/gauss_newton.py): a
    # Gaussian of 1 px keeps the pixel noise out of J^T J; 0 = the bilinear interpolant's own.
    gradient_sigma_px: float = 1.0
    # the focal length fitted to the landmarks before the stages (landmark_init.fit_focal;
    # `fitting.photos.fit_people` applies it, a Fitter of one camera refuses it), else the
    # camera's as given
    fit_focal: bool = False

    def __post_init__(self):
        bad = [s for s in self.stages if s not in STAGE_NAMES]
        if bad or not self.stages:
            raise ConfigError(f"unknown stage(s) {bad or self.stages}; choose from "
                              f"{', '.join(STAGE_NAMES)}")
        if self.optimizer not in ("gn", "adam"):
            raise ConfigError(f"optimizer must be 'gn' or 'adam', got {self.optimizer!r}")
        if self.opt_iterations < 0 or self.pose_iterations < 0:
            raise ConfigError("iteration counts must be >= 0")
        if self.samples is not None and self.samples < 1:
            raise ConfigError(f"the vertex samples must be at least 1 (or all), got "
                              f"{self.samples}")
        object.__setattr__(self, "opt_parts", opt_parts(self.opt_parts))
        if self.visibility not in VISIBILITY:
            raise ConfigError(f"visibility must be one of {', '.join(VISIBILITY)}, got "
                              f"{self.visibility!r}")
        if not 0 <= self.albedo_detail <= 200:
            raise ConfigError(f"the albedo detail modes must be 0..200, got {self.albedo_detail}")
        if not (np.isfinite(self.gradient_sigma_px) and 0 <= self.gradient_sigma_px <= 10):
            raise ConfigError(f"the image gradient's scale must be 0..10 px, got "
                              f"{self.gradient_sigma_px}")
        if not (np.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise ConfigError(f"the landmark noise must be a positive number of pixels, got "
                              f"{self.sigma_px}")


@dataclass
class FitResult:
    x: np.ndarray  # (B, size) final codes
    vertices: list  # per image (N, 3) model-frame vertices (refined when Refine ran)
    log: list = field(default_factory=list)  # per stage: name, energy, seconds, ...
    landmark_vertices: list = field(default_factory=list)  # per image (68,) or None
    # stage -> (x (B, size), vertices list, albedo list)
    snapshots: dict = field(default_factory=dict)
    # per image (N, 3): the fitted albedo, the code's modes plus Opt's skin-colour detail
    albedo: list = field(default_factory=list)


def _check_plausible(model, camera: Camera, x: np.ndarray, after: str, progress) -> None:
    """Fail with one line when a stage's result is no picture of a face: shape coefficients
    beyond the prior's plausible range, the face behind or at the camera, or no vertex
    visible (front-facing and inside the image, as the point integrator sees it; computed
    in numpy, so a landmark-only fit needs no Dr.Jit kernel). An albedo beyond that range
    leaves the shape usable: a warning."""
    from ..camera import pose_to_camera
    from ..code import MAX_SIGMA
    from ..errors import CodeError
    from ..integrators.render import check_renderable

    code = model.layout().split(x)
    beta = np.abs(code.beta)
    if beta.size and beta.max() > MAX_SIGMA:
        progress(f"  warning: after the {after} stage the albedo reaches {beta.max():.3g} prior "
                 "standard deviations (the light or the photo is outside what the model "
                 "explains); the shape is kept")
    try:
        check_renderable(model, code, camera, parts=("alpha", "delta"))
    except CodeError as e:
        raise LandmarkError(f"after the {after} stage {e}; check the landmarks, the image and "
                            "the field of view (--fov)") from None
    V = model.shape(code.alpha, code.delta)
    R, t = pose_to_camera(code.rotation, code.translation)
    P, n = V @ R.T + t, model.vertex_normals(V) @ R.T
    uv = camera.project(P)
    visible = (np.einsum("ij,ij->i", n, P) < 0) & (uv[:, 0] >= 0) & \
        (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & (uv[:, 1] < camera.height)
    if not visible.any():
        raise LandmarkError(f"after the {after} stage the fitted face lies outside the image "
                            "(no vertex is visible); check the landmarks and the field of view "
                            "(--fov)")


class Fitter:
    """The pipeline for one model and camera; keeps its solvers between calls."""

    def __init__(self, model, camera: Camera):
        self.model, self.camera = model, camera
        self._solvers: dict = {}
        self._opt_models: dict = {}

    def opt_model(self, albedo_detail: int):
        """The model Opt fits: this one, its albedo basis extended by `albedo_detail`
        harmonics of skin-colour detail (`model.albedo.detail_basis`) when not 0."""
        if not albedo_detail:
            return self.model
        if albedo_detail not in self._opt_models:
            from ..model.albedo import detail_basis

            m = self.model
            basis, sigma = detail_basis(m, albedo_detail)
            self._opt_models[albedo_detail] = m.with_albedo(
                m.albedo_mean, np.concatenate([m.albedo_basis, basis.astype(
                    m.albedo_basis.dtype)]), np.concatenate([m.albedo_sigma, sigma]),
                f"{m.albedo_source} + {albedo_detail} detail harmonics")
        return self._opt_models[albedo_detail]

    def solver(self, settings: FitSettings):
        """The Gauss-Newton solver for these settings, reseeded: the same samples for the
        same input, every call."""
        from .gauss_newton import GaussNewton

        key = (settings.weights, settings.samples, settings.visibility, settings.robust,
               settings.foreshortening, settings.albedo_detail, settings.gradient_sigma_px)
        if key not in self._solvers:
            self._solvers[key] = GaussNewton(
                self.opt_model(settings.albedo_detail), self.camera, settings.weights,
                settings.samples, visibility=settings.visibility, robust=settings.robust,
                foreshortening=settings.foreshortening,
                gradient_sigma=settings.gradient_sigma_px)
        gn = self._solvers[key]
        gn.sampler.reseed(0)
        return gn

    def fit(self, observations: list[Observation], settings: FitSettings = FitSettings(),
            init=None, progress=print) -> FitResult:
        """Fit the model to the observations; `init` (B, size) codes replace the mean face."""
        from .adam import adam
        from .landmark_init import contour_landmark_vertices, fit_landmarks_robust

        if settings.fit_focal:
            raise ConfigError("a Fitter has one camera: fit_focal chooses the camera before it "
                              "(fitting.photos.fit_people does, or landmark_init.fit_focal "
                              "gives the camera for a Fitter)")
        model, camera = self.model, self.camera
        lay = model.layout()
        B = len(observations)
        X = np.stack([lay.join(lay.default()) for _ in range(B)]) if init is None else \
            np.atleast_2d(np.asarray(init, dtype=np.float64)).copy()
        log, snapshots = [], {}
        t_all = time.perf_counter()
        # Opt and the path stage weigh the 68 by the noise the landmark stage assumes
        obs_used = [dataclasses.replace(o, sigma_px=settings.sigma_px) for o in observations]
        if "landmarks" in settings.stages:
            t0 = time.perf_counter()
            rms, dropped = [], []
            for b, obs in enumerate(observations):
                if not obs.has_landmarks:
                    raise LandmarkError("the landmarks stage needs landmarks for every image "
                                        "(--landmarks FILE ...), or leave it out of --stages")
                # From an encoder's prediction (init) the landmark solve starts at its pose
                # and shape instead of searching the pose of the mean face.
                f = fit_landmarks_robust(model, camera, obs.landmarks, obs.confidence,
                                         settings.sigma_px, code=lay.split(X[b]),
                                         warm=init is not None, where=f"image {b + 1}",
                                         dense=obs.dense)
                X[b] = lay.join(f.code)
                # Opt uses the landmarks the robust fit kept, with the contour it slid.
                n = len(obs.landmarks)
                obs_used[b] = dataclasses.replace(
                    obs_used[b], landmark_vertices=f.vertices[:n],
                    confidence=np.where(f.dropped[:n], 0.0, obs.confidence),
                    dense=None if obs.dense is None else dataclasses.replace(
                        obs.dense, weight=np.where(f.dropped[n:], 0.0, obs.dense.weight)))
                rms.append(f.rms_px)
                dropped.append(np.flatnonzero(f.dropped).tolist())
                if f.dropped.any():
                    progress(f"  image {b + 1}: left out {int(f.dropped.sum())} outlying "
                             f"landmark(s): {', '.join(map(str, dropped[-1]))}")
            if B > 1:  # one person: start from the mean of the per-image identities
                s = lay.slices()["alpha"]
                X[:, s] = X[:, s].mean(0)
            log.append({"stage": "landmarks", "seconds": time.perf_counter() - t0,
                        "landmark_rms_px": rms, "landmarks_left_out": dropped})
            snapshots["landmarks"] = (X.copy(), _shapes(model, X), _albedos(model, X))
            progress(f"  landmarks: reprojection RMS {', '.join(f'{r:.2f}' for r in rms)} px "
                     f"({log[-1]['seconds']:.2f} s)")
        else:
            for b, obs in enumerate(observations):
                if obs.has_landmarks and obs.landmark_vertices is None:
                    obs_used[b] = dataclasses.replace(obs_used[b], landmark_vertices=(
                        contour_landmark_vertices(model, camera, lay.split(X[b]),
                                                  obs.landmarks, obs.confidence)))
        for b in range(B):
            _check_plausible(model, camera, X[b],
                             "landmark" if "landmarks" in settings.stages else "starting",
                             progress)
        if "opt" in settings.stages:
            t0 = time.perf_counter()
            if settings.optimizer == "gn":
                gn = self.solver(settings)
                obs = obs_used if B > 1 else obs_used[0]
                X_opt = _with_albedo_size(lay, gn.model.layout(), X)
                r1 = gn.run(X_opt if B > 1 else X_opt[0], obs, settings.pose_iterations,
                            "pose", progress=progress)
                r2 = gn.run(r1.x, obs, settings.opt_iterations, settings.opt_parts,
                            progress=progress)
                # The code keeps the model's albedo modes; the fit's albedo keeps the detail.
                albedo = _albedos(gn.model, np.atleast_2d(r2.x))
                X = _with_albedo_size(gn.model.layout(), lay, np.atleast_2d(r2.x))
                energies = r1.energies + r2.energies[1:]
            else:
                energies = []
                for b, obs in enumerate(obs_used):
                    r = adam(model, camera, X[b], obs, settings.adam_iterations,
                             stage=settings.opt_parts, weights=settings.weights,
                             samples=settings.samples, progress=progress)
                    X[b] = r.x
                    energies.append(r.energies)
                albedo = _albedos(model, X)
            log.append({"stage": "opt", "optimizer": settings.optimizer, "energies": energies,
                        "seconds": time.perf_counter() - t0})
            for b in range(B):
                _check_plausible(model, camera, X[b], "opt", progress)
            snapshots["opt"] = (X.copy(), _shapes(model, X), albedo)
            progress(f"  opt ({settings.optimizer}): {log[-1]['seconds']:.2f} s")
        if "opt" not in settings.stages:
            albedo = _albedos(model, X)
        if "path" in settings.stages:
            from .path_stage import fit_path

            t0 = time.perf_counter()
            p = fit_path(model, camera, X, obs_used, albedo, settings.path, progress)
            X, albedo = p.x, p.albedo
            for b in range(B):
                _check_plausible(model, camera, X[b], "path", progress)
            snapshots["path"] = (X.copy(), _shapes(model, X), albedo)
            log.append({"stage": "path", "seconds": time.perf_counter() - t0,
                        "iterations": p.iterations, "energies": p.energies,
                        "resolution": list(p.resolution),
                        "integrator": settings.path.integrator})
            progress(f"  path ({settings.path.integrator}, {p.iterations} iterations at "
                     f"{p.resolution[0]}x{p.resolution[1]}): {log[-1]['seconds']:.2f} s")
        vertices = _shapes(model, X)
        if "refine" in settings.stages:
            t0 = time.perf_counter()
            refined = []
            for b, obs in enumerate(obs_used):
                rr = refine(model, camera, X[b], obs.image, settings.refine, progress=progress,
                            albedo=albedo[b])
                refined.append(rr.vertices)
            vertices = refined
            snapshots["refine"] = (X.copy(), refined, albedo)
            log.append({"stage": "refine", "seconds": time.perf_counter() - t0})
            progress(f"  refine: {log[-1]['seconds']:.2f} s")
        log.append({"stage": "total", "seconds": time.perf_counter() - t_all})
        return FitResult(x=X, vertices=vertices, log=log, albedo=albedo,
                         landmark_vertices=[o.landmark_vertices for o in obs_used],
                         snapshots=snapshots)


def fit(model, camera: Camera, observations: list[Observation],
        settings: FitSettings = FitSettings(), init=None, progress=print) -> FitResult:
    """`Fitter(model, camera).fit(...)` once (see the module docstring)."""
    return Fitter(model, camera).fit(observations, settings, init, progress)


def _with_albedo_size(src, dst, X: np.ndarray) -> np.ndarray:
    """Codes X (B, src.size) in layout dst: albedo coefficients cut or padded with zeros."""
    out = []
    for x in X:
        c = src.split(x)
        beta = np.zeros(dst.n_alb)
        n = min(dst.n_alb, src.n_alb)
        beta[:n] = c.beta[:n]
        out.append(dst.join(dataclasses.replace(c, beta=beta)))
    return np.stack(out)


def _albedos(model, X) -> list:
    lay = model.layout()
    return [model.albedo(lay.split(x).beta) for x in X]


def _shapes(model, X) -> list:
    lay = model.layout()
    return [model.shape(lay.split(x).alpha, lay.split(x).delta) for x in X]


def write_outputs(out_dir, model, camera: Camera, observations: list[Observation],
                  result: FitResult, names: list[str], settings: FitSettings,
                  summary_name: str = "fit.json") -> dict:
    """Write a fit's files into the folder `out_dir` and its summary as `summary_name`, and
    return the summary. To make a folder appear whole (as `mi-face fit` does), write into
    `fileio.output_folder(...)`."""
    from ..data.images import write_exr, write_png
    from ..fileio import atomic_write_text
    from ..integrators.render import render_fitted

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lay = model.layout()
    files = []
    for b, (obs, name) in enumerate(zip(observations, names, strict=True)):
        c = lay.split(result.x[b])
        V = result.vertices[b]
        albedo = result.albedo[b] if result.albedo else model.albedo(c.beta)
        lay.save(c, out / f"{name}.code.json")
        model.export_mesh(out / f"{name}.ply", V, albedo)
        model.export_mesh(out / f"{name}.obj", V, albedo)
        files += [f"{name}.code.json", f"{name}.ply", f"{name}.obj"]
        for kind in ("point", "raster"):
            img = render_fitted(model, result.x[b], V, camera, kind, albedo)
            write_exr(out / f"{name}_{kind}.exr", img)
            write_png(out / f"{name}_{kind}.png", img)
            files += [f"{name}_{kind}.exr", f"{name}_{kind}.png"]
            if kind == "raster":
                write_png(out / f"{name}_overlay.png", _overlay(model, camera, result, b, obs,
                                                               img, V))
                files.append(f"{name}_overlay.png")
        if model.uv is not None and model.uv_triangles is not None:
            files += _write_textures(out, name, model, result.x[b], V, camera, obs.image,
                                     albedo)
    summary = {"images": names, "model": model.name, "vertices": model.n_vertices,
               "camera": dataclasses.asdict(camera), "stages": list(settings.stages),
               "landmark_noise_px": settings.sigma_px, "optimizer": settings.optimizer,
               "visibility": settings.visibility, "robust": settings.robust,
               "foreshortening": settings.foreshortening,
               "albedo_detail": settings.albedo_detail,
               "gradient_sigma_px": settings.gradient_sigma_px,
               "fit_focal": settings.fit_focal,
               **({"path": dataclasses.asdict(settings.path)} if "path" in settings.stages
                  else {}),
               "log": result.log, "files": files}
    atomic_write_text(out / summary_name, json.dumps(summary, indent=1, default=_jsonable))
    return summary


TEXTURE_PX = 512
OVERLAY_BLEND = 0.7  # the render's share where it covers the photo


def _overlay(model, camera: Camera, result: FitResult, b: int, obs: Observation, render,
             V) -> np.ndarray:
    """The fit at a glance (linear RGB): the shaded model blended over the photo, the given
    landmarks (green) and where the fit's landmark vertices project (red)."""
    from PIL import Image, ImageDraw

    from ..data.color import encoded_to_linear, linear_to_srgb8

    mask = render.sum(-1, keepdims=True) > 0
    mixed = np.where(mask, OVERLAY_BLEND * render + (1 - OVERLAY_BLEND) * obs.image, obs.image)
    if not obs.has_landmarks:
        return mixed
    im = Image.fromarray(linear_to_srgb8(mixed))
    draw = ImageDraw.Draw(im)
    lv = result.landmark_vertices[b] if result.landmark_vertices else None
    lv = model.landmarks if lv is None else lv
    c = model.layout().split(result.x[b])
    used = (lv >= 0) & (obs.confidence > 0)
    given, at = obs.landmarks[used], lv[used]
    if obs.dense is not None:
        on = (obs.dense.vertices >= 0) & (obs.dense.weight > 0)
        given, at = np.concatenate([given, obs.dense.uv[on]]), \
            np.concatenate([at, obs.dense.vertices[on]])
    fitted = camera.project_posed(V[at], c.rotation, c.translation)
    # Dots sized to the face, not the photo (a small face in a large photo drowned under its
    # 250 dense points): a 68-point face spreads ~80 px at 240 px, its dots 1.5 px; the
    # dense points, several times as many, half that.
    spread = float(np.linalg.norm(given - given.mean(0), axis=1).mean()) if len(given) else 0.0
    r = max(1.0, spread / 50 / (2 if obs.dense is not None else 1))
    for (x, y), colour in [*((p, (60, 230, 60)) for p in given),
                           *((p, (240, 50, 50)) for p in fitted)]:
        draw.ellipse((x - r, y - r, x + r, y + r), fill=colour)
    return encoded_to_linear(np.asarray(im))


def _write_textures(out: Path, name: str, model, x, V, camera: Camera, image,
                    albedo) -> list[str]:
    """The photo's colours and the fitted albedo in the model's UV layout, and an OBJ that
    maps the photo texture (`integrators.texture`)."""
    from ..data.images import write_png
    from ..integrators.texture import photo_texture, write_textured_obj

    tex = photo_texture(model, x, V, camera, image, TEXTURE_PX, albedo)
    write_png(out / f"{name}_texture.png", tex.photo)
    write_png(out / f"{name}_albedo_texture.png", tex.albedo)
    write_textured_obj(out / f"{name}_textured.obj", model, V, f"{name}_texture.png")
    return [f"{name}_texture.png", f"{name}_albedo_texture.png", f"{name}_textured.obj",
            f"{name}_textured.mtl"]


def _jsonable(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    raise TypeError(type(o))
