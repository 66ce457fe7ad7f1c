"""The fitting stages behind one interface, and their registry `STAGES`.

A stage takes the fit so far (`FitState`: the codes of B images of one person, the observations
as the later stages use them, the albedo and vertices when a stage made them apart from the
code) and moves it on; `pipeline.Fitter.fit` runs the chosen ones in the registry's order and
does, once for all of them, what is common: the timing, the log line, the snapshot and the check
that a code-changing stage left a picture of a face. A stage's settings are a frozen dataclass,
the field `settings_field` of `FitSettings` (None: the stage has none of its own).

    landmarks  landmark_init.fit_landmarks_robust    pose, identity, expression from the 68
    opt        gauss_newton.GaussNewton / adam.adam  the photometric fit on the point integrator
    path       path_stage.fit_path                   the same energy, path traced, by Adam
    refine     refine.refine                         per-vertex displacements (shape from shading)

A new stage is a class with the four attributes and `run` below, one entry in `STAGES` (its
position is where it runs) and, when it has settings, one field of `FitSettings`;
docs/architecture.md has the worked example.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING, ClassVar, Protocol

import numpy as np

from ..errors import LandmarkError
from .problem import OptSettings

if TYPE_CHECKING:
    from .path_stage import PathSettings
    from .pipeline import Fitter
    from .refine import RefineSettings


@dataclass
class FitState:
    """The fit between stages. `x` (B, size): the codes in the model's layout. `used`: per image
    the observation the photometric stages fit (the landmark noise set, the slid contour and the
    landmarks the robust landmark fit left out); the caller's `observations` stay untouched.
    `albedo` / `vertices`: per image (N, 3) when a stage made them apart from the code (Opt's
    skin-colour detail, Refine's displacements), else None: the code's own."""

    x: np.ndarray
    observations: list
    used: list
    sigma_px: float
    warm: bool  # started from given codes (an encoder's), not the mean face
    albedo: list | None = None
    vertices: list | None = None

    def albedos(self, model) -> list:
        return self.albedo if self.albedo is not None else code_albedos(model, self.x)

    def shapes(self, model) -> list:
        return self.vertices if self.vertices is not None else code_shapes(model, self.x)


class Stage(Protocol):
    name: ClassVar[str]
    label: ClassVar[str]  # in messages: "after the {label} stage"
    settings_field: ClassVar[str | None]  # its settings' field of FitSettings
    changes_code: ClassVar[bool]  # the fit's plausibility is checked after it

    def run(self, fitter: Fitter, state: FitState, settings, progress) -> tuple[dict, str]:
        """Move `state` on (in place); return the stage's log entry and a few words for its
        progress line."""


class LandmarkStage:
    """Pose, identity and expression from the 68 landmarks (and dense points), per image; with
    several images, identity starts at the mean of theirs."""

    name, label, settings_field, changes_code = "landmarks", "landmark", None, True

    def run(self, fitter, state, settings, progress):
        from .landmark_init import fit_landmarks_robust

        model, lay = fitter.model, fitter.model.layout()
        rms, dropped = [], []
        for b, obs in enumerate(state.observations):
            if not obs.has_landmarks:
                raise LandmarkError("the landmarks stage needs landmarks for every image "
                                    "(--landmarks FILE ...), or leave it out of --stages")
            # From an encoder's prediction the landmark solve starts at its pose and shape
            # instead of searching the pose of the mean face.
            f = fit_landmarks_robust(model, fitter.camera, obs.landmarks, obs.confidence,
                                     state.sigma_px, code=lay.split(state.x[b]),
                                     warm=state.warm, where=f"image {b + 1}", dense=obs.dense)
            state.x[b] = lay.join(f.code)
            # The later stages use the landmarks the robust fit kept, with the contour it slid.
            n = len(obs.landmarks)
            state.used[b] = dataclasses.replace(
                state.used[b], landmark_vertices=f.vertices[:n],
                confidence=np.where(f.dropped[:n], 0.0, obs.confidence),
                dense=None if obs.dense is None else dataclasses.replace(
                    obs.dense, weight=np.where(f.dropped[n:], 0.0, obs.dense.weight)))
            rms.append(f.rms_px)
            dropped.append(np.flatnonzero(f.dropped).tolist())
            if f.dropped.any():
                progress(f"  image {b + 1}: left out {int(f.dropped.sum())} outlying "
                         f"landmark(s): {', '.join(map(str, dropped[-1]))}")
        if len(state.x) > 1:  # one person: start from the mean of the per-image identities
            s = lay.slices()["alpha"]
            state.x[:, s] = state.x[:, s].mean(0)
        state.albedo = state.vertices = None
        return ({"landmark_rms_px": rms, "landmarks_left_out": dropped},
                f"reprojection RMS {', '.join(f'{r:.2f}' for r in rms)} px")


class OptStage:
    """The photometric fit (thesis ch. 4): Gauss-Newton (or Adam) on `problem`'s energy, first
    the pose and light alone, then every part of `OptSettings.parts`."""

    name, label, settings_field, changes_code = "opt", "opt", "opt", True

    def run(self, fitter, state, settings: OptSettings, progress):
        model, lay = fitter.model, fitter.model.layout()
        if settings.optimizer == "gn":
            gn = fitter.solver(settings)
            one = len(state.x) == 1
            obs = state.used[0] if one else state.used
            X = with_albedo_size(lay, gn.model.layout(), state.x)
            r1 = gn.run(X[0] if one else X, obs, settings.pose_iterations, "pose",
                        progress=progress)
            r2 = gn.run(r1.x, obs, settings.iterations, settings.parts, progress=progress)
            # The code keeps the model's albedo modes; the fit's albedo keeps the detail.
            state.albedo = code_albedos(gn.model, np.atleast_2d(r2.x))
            state.x = with_albedo_size(gn.model.layout(), lay, np.atleast_2d(r2.x))
            energies = r1.energies + r2.energies[1:]
        else:
            from .adam import adam

            energies = []
            for b, obs in enumerate(state.used):
                r = adam(model, fitter.camera, state.x[b], obs, settings.adam_iterations,
                         stage=settings.parts, weights=settings.weights,
                         samples=settings.samples, progress=progress)
                state.x[b] = r.x
                energies.append(r.energies)
            state.albedo = None
        state.vertices = None
        return {"optimizer": settings.optimizer, "energies": energies}, settings.optimizer


class PathStage:
    """Opt's energy on path-traced images (`path_stage.fit_path`), from Opt's result."""

    name, label, settings_field, changes_code = "path", "path", "path", True

    def run(self, fitter, state, settings: PathSettings, progress):
        from .path_stage import fit_path

        p = fit_path(fitter.model, fitter.camera, state.x, state.used,
                     state.albedos(fitter.model), settings, progress)
        state.x, state.albedo, state.vertices = p.x, p.albedo, None
        return ({"iterations": p.iterations, "energies": p.energies,
                 "resolution": list(p.resolution), "integrator": settings.integrator},
                f"{settings.integrator}, {p.iterations} iterations at "
                f"{p.resolution[0]}x{p.resolution[1]}")


class RefineStage:
    """Per-vertex displacements from shading (`refine.refine`); the code stays."""

    name, label, settings_field, changes_code = "refine", "refine", "refine", False

    def run(self, fitter, state, settings: RefineSettings, progress):
        from .refine import refine

        albedo = state.albedos(fitter.model)
        state.vertices = [refine(fitter.model, fitter.camera, state.x[b], obs.image, settings,
                                 progress=progress, albedo=albedo[b]).vertices
                          for b, obs in enumerate(state.used)]
        state.albedo = albedo
        return {}, ""


# The stages in the order they run.
STAGES: dict[str, Stage] = {s.name: s for s in (LandmarkStage(), OptStage(), PathStage(),
                                                 RefineStage())}


def with_albedo_size(src, dst, X: np.ndarray) -> np.ndarray:
    """Codes X (B, src.size) in layout dst: albedo coefficients cut or padded with zeros."""
    out = []
    for x in X:
        c = src.split(x)
        beta = np.zeros(dst.n_alb)
        n = min(dst.n_alb, src.n_alb)
        beta[:n] = c.beta[:n]
        out.append(dst.join(dataclasses.replace(c, beta=beta)))
    return np.stack(out)


def code_albedos(model, X) -> list:
    """Per code of X (B, size): its albedo (N, 3)."""
    lay = model.layout()
    return [model.albedo(lay.split(x).beta) for x in X]


def code_shapes(model, X) -> list:
    """Per code of X (B, size): its vertices (N, 3) in the model frame."""
    lay = model.layout()
    return [model.shape(lay.split(x).alpha, lay.split(x).delta) for x in X]
