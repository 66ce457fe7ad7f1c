"""Fitting a face model to images: landmark initialisation, Opt (Gauss-Newton or Adam), the
path-traced stage and Refine (per-vertex displacements); see `pipeline.Fitter`."""

from .gauss_newton import GaussNewton
from .inputs import read_observations
from .path_stage import PathResult, PathSettings, fit_path
from .pipeline import FitResult, FitSettings, Fitter, fit, write_outputs
from .problem import OPT_WEIGHTS, STAGES, Observation, OptResult
from .refine import REFINE_WEIGHTS, RefineSettings, refine

__all__ = ["OPT_WEIGHTS", "REFINE_WEIGHTS", "STAGES", "FitResult", "FitSettings", "Fitter",
           "GaussNewton", "Observation", "OptResult", "PathResult", "PathSettings",
           "RefineSettings", "fit", "fit_path", "read_observations", "refine", "write_outputs"]
