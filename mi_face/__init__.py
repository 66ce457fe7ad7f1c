"""mi_face: face reconstruction by inverse rendering with Mitsuba 3 and Dr.Jit.

The face-model layer (numpy) imports no renderer; the integrators initialise Dr.Jit on first
use (`mi_face.backend`).
"""

from .camera import Camera
from .code import Code, CodeLayout
from .errors import (
    BackendError,
    CodeError,
    ConfigError,
    ImageError,
    LandmarkError,
    MiFaceError,
    ModelFileError,
)
from .model.builtin import builtin_model
from .model.face_model import FaceModel
from .model.importers import import_model, load_model

__version__ = "0.1.0"

__all__ = [
    "BackendError", "Camera", "Code", "CodeError", "CodeLayout", "ConfigError", "FaceModel",
    "ImageError", "LandmarkError", "MiFaceError", "ModelFileError", "builtin_model",
    "import_model", "load_model",
]
