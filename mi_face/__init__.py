"""mi_face: face reconstruction by inverse rendering with Mitsuba 3 and Dr.Jit.

The face-model layer (numpy) imports no renderer; the integrators initialise Dr.Jit on first
use (`mi_face.backend`).
"""

import os as _os

# Before torch (if ever imported) loads OpenMP: idle workers must sleep, not spin against
# Dr.Jit's thread pool (see mi_face.nets.threads).
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .camera import Camera  # noqa: E402
from .code import Code, CodeLayout  # noqa: E402
from .errors import (  # noqa: E402
    BackendError,
    CodeError,
    ConfigError,
    ImageError,
    LandmarkError,
    MiFaceError,
    ModelFileError,
)
from .model.builtin import builtin_model  # noqa: E402
from .model.face_model import FaceModel  # noqa: E402
from .model.importers import import_model, load_model  # noqa: E402

__version__ = "0.1.0"

__all__ = [
    "BackendError", "Camera", "Code", "CodeError", "CodeLayout", "ConfigError", "FaceModel",
    "ImageError", "LandmarkError", "MiFaceError", "ModelFileError", "builtin_model",
    "import_model", "load_model",
]
