"""Fitting a face model to images: landmark initialisation, Opt (Gauss-Newton or Adam) and
Refine (per-vertex displacements); see `pipeline.Fitter`."""

from .gauss_newton import GaussNewton
from .inputs import read_observations
from .pipeline import FitResult, FitSettings, Fitter, fit, write_outputs
from .problem import OPT_WEIGHTS, STAGES, Observation, OptResult
from .refine import REFINE_WEIGHTS, RefineSettings, refine

__all__ = ["OPT_WEIGHTS", "REFINE_WEIGHTS", "STAGES", "FitResult", "FitSettings", "Fitter",
           "GaussNewton", "Observation", "OptResult", "RefineSettings", "fit",
           "read_observations", "refine", "write_outputs"]
