"""The exceptions a user can trigger, one per kind of mistake.

`mi_face.cli` catches `MiFaceError` and prints its message as one line with a non-zero exit code;
library users catch the specific subclass they care about.
"""


class MiFaceError(Exception):
    """Base class of every error caused by user input or the environment."""

    exit_code = 2


class BackendError(MiFaceError):
    """No usable Dr.Jit/Mitsuba backend (e.g. libLLVM missing or older than 16)."""

    exit_code = 3


class ModelFileError(MiFaceError):
    """A face-model file is missing, corrupt, truncated or inconsistent."""


class CodeError(MiFaceError):
    """A code vector or code file does not match the model's layout, or holds NaN/inf."""


class ImageError(MiFaceError):
    """An image is missing, empty, unreadable or has the wrong channel layout."""


class LandmarkError(MiFaceError):
    """Landmarks are missing, have the wrong count, or fall outside the image."""


class ConfigError(MiFaceError):
    """An option or configuration value is invalid."""


class OutputError(MiFaceError):
    """An output cannot be written: it exists (and replacing it was not asked for), it is not
    a folder, its place is not writable, or another process is writing it."""
