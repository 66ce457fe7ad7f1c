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
from .path_stage import PathSettings
from .problem import Observation, OptSettings
from .refine import RefineSettings
from .stages import STAGES, FitState

# Refine is not a default stage: on every path-traced benchmark it changes the shape by a few
# hundredths of a millimetre, and where the skin has colour detail it carves that detail into
# the surface, worse than Opt's shape on 40-70 % of the cases (docs/notes/fitting-log.md).
DEFAULT_STAGES = ("landmarks", "opt")


@dataclass(frozen=True)
class FitSettings:
    """What `Fitter.fit` runs: the stages (names of `stages.STAGES`, run in its order) and the
    settings of each."""

    stages: tuple = DEFAULT_STAGES
    # the 68 landmarks' detection noise: the landmark stage's MAP weights, and Opt's and the
    # path stage's landmark confidences (problem.OPT_SIGMA_PX)
    sigma_px: float = 2.0
    # the focal length fitted to the landmarks before the stages (landmark_init.fit_focal;
    # `fitting.photos.fit_people` applies it, a Fitter of one camera refuses it), else the
    # camera's as given
    fit_focal: bool = False
    opt: OptSettings = OptSettings()
    path: PathSettings = PathSettings()  # the path-traced stage (fitting/path_stage.py)
    refine: RefineSettings = RefineSettings()

    def __post_init__(self):
        object.__setattr__(self, "stages", tuple(self.stages))
        bad = [s for s in self.stages if s not in STAGES]
        if bad or not self.stages:
            raise ConfigError(f"unknown stage(s) {bad or self.stages}; choose from "
                              f"{', '.join(STAGES)}")
        if not (np.isfinite(self.sigma_px) and self.sigma_px > 0):
            raise ConfigError(f"the landmark noise must be a positive number of pixels, got "
                              f"{self.sigma_px}")

    def with_opt(self, **changes) -> FitSettings:
        """These settings with Opt's changed: `FitSettings().with_opt(iterations=2)`."""
        return dataclasses.replace(self, opt=dataclasses.replace(self.opt, **changes))


@dataclass
class FitResult:
    x: np.ndarray  # (B, size) final codes
    vertices: list  # per image (N, 3) model-frame vertices (refined when Refine ran)
    log: list = field(default_factory=list)  # per stage: name, seconds, ...; then the total
    landmark_vertices: list = field(default_factory=list)  # per image (68,) or None
    # stage -> (x (B, size), vertices list, albedo list); "init" first: the given start
    snapshots: dict = field(default_factory=dict)
    # per image (N, 3): the fitted albedo, the code's modes plus Opt's skin-colour detail
    albedo: list = field(default_factory=list)


def _check_plausible(model, camera: Camera, x: np.ndarray, after: str, progress) -> None:
    """Fail with one line when a stage's result is no picture of a face: shape coefficients
    beyond the prior's plausible range, the face behind or at the camera, or no vertex
    visible (`integrators.render.check_renderable`). An albedo beyond that range leaves the
    shape usable: a warning."""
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

    def solver(self, settings: OptSettings):
        """The Gauss-Newton solver for Opt's settings, reseeded: the same samples for the
        same input, every call. Kept per value of the settings but for the iteration
        counts, the parts and the optimizer, which a solver does not hold."""
        from .gauss_newton import GaussNewton

        key = dataclasses.replace(settings, pose_iterations=0, iterations=0, adam_iterations=0,
                                  optimizer="gn", parts=OptSettings.parts)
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
        from .landmark_init import contour_landmark_vertices

        if settings.fit_focal:
            raise ConfigError("a Fitter has one camera: fit_focal chooses the camera before it "
                              "(fitting.photos.fit_people does, or landmark_init.fit_focal "
                              "gives the camera for a Fitter)")
        model, camera = self.model, self.camera
        lay = model.layout()
        X = np.stack([lay.join(lay.default()) for _ in observations]) if init is None else \
            np.atleast_2d(np.asarray(init, dtype=np.float64)).copy()
        # the later stages weigh the 68 by the noise the landmark stage assumes
        state = FitState(x=X, observations=observations, sigma_px=settings.sigma_px,
                         used=[dataclasses.replace(o, sigma_px=settings.sigma_px)
                               for o in observations], warm=init is not None)
        log, snapshots = [], {}
        if init is not None:  # the start, so that what a stage adds to it can be measured
            snapshots["init"] = (X.copy(), state.shapes(model), state.albedos(model))
        t_all = time.perf_counter()
        if "landmarks" not in settings.stages:
            # Without the landmark stage's correspondences, the model's landmark vertices
            # with the jaw slid at the starting pose.
            for b, obs in enumerate(state.used):
                if obs.has_landmarks and obs.landmark_vertices is None:
                    state.used[b] = dataclasses.replace(obs, landmark_vertices=(
                        contour_landmark_vertices(model, camera, lay.split(X[b]),
                                                  obs.landmarks, obs.confidence)))
            for x in X:
                _check_plausible(model, camera, x, "starting", progress)
        for name, stage in STAGES.items():
            if name not in settings.stages:
                continue
            t0 = time.perf_counter()
            own = getattr(settings, stage.settings_field) if stage.settings_field else None
            entry, detail = stage.run(self, state, own, progress)
            seconds = time.perf_counter() - t0
            log.append({"stage": name, **entry, "seconds": seconds})
            if stage.changes_code:
                for x in state.x:
                    _check_plausible(model, camera, x, stage.label, progress)
            snapshots[name] = (state.x.copy(), state.shapes(model), state.albedos(model))
            progress(f"  {name}{f' ({detail})' if detail else ''}: {seconds:.2f} s")
        log.append({"stage": "total", "seconds": time.perf_counter() - t_all})
        return FitResult(x=state.x, vertices=state.shapes(model), log=log,
                         albedo=state.albedos(model),
                         landmark_vertices=[o.landmark_vertices for o in state.used],
                         snapshots=snapshots)


def fit(model, camera: Camera, observations: list[Observation],
        settings: FitSettings = FitSettings(), init=None, progress=print) -> FitResult:
    """`Fitter(model, camera).fit(...)` once (see the module docstring)."""
    return Fitter(model, camera).fit(observations, settings, init, progress)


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
               "camera": dataclasses.asdict(camera), "settings": dataclasses.asdict(settings),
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
