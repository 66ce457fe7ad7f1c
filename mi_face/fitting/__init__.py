"""Fitting a face model to images: landmark initialisation, Opt (Gauss-Newton or Adam), the
path-traced stage and Refine (per-vertex displacements), the stages of `stages.STAGES` that
`pipeline.Fitter` runs."""

from .gauss_newton import GaussNewton
from .inputs import read_observations
from .path_stage import PathResult, PathSettings, fit_path
from .pipeline import FitResult, FitSettings, Fitter, fit, write_outputs
from .problem import OPT_PHASES, OPT_WEIGHTS, Observation, OptResult, OptSettings
from .refine import REFINE_WEIGHTS, RefineSettings, refine
from .stages import STAGES, FitState, Stage

__all__ = ["OPT_PHASES", "OPT_WEIGHTS", "REFINE_WEIGHTS", "STAGES", "FitResult", "FitSettings",
           "FitState", "Fitter", "GaussNewton", "Observation", "OptResult", "OptSettings",
           "PathResult", "PathSettings", "RefineSettings", "Stage", "fit", "fit_path",
           "read_observations", "refine", "write_outputs"]
