"""One entry point for every supported model format (used by `mi-face model import`)."""

from __future__ import annotations

from pathlib import Path

from ..errors import ModelFileError
from .face_model import FaceModel

FORMATS = ("ict", "bfm2009", "bfm2017", "flame", "sfm", "mi_face")


def import_model(fmt: str, path, *, landmarks=None, blendshapes=None, units: str | None = None,
                 area: str | None = None) -> FaceModel:
    """Read a model of format `fmt` (one of FORMATS) and return it normalised to mm.

    `landmarks`: a landmark index file for formats without iBUG landmarks (BFM, FLAME, SFM);
    `blendshapes`: an eos blendshapes file for SFM; `area`: ICT face area ("full"/"narrow").
    """
    from . import bfm, flame, ict, sfm

    fmt = fmt.lower()
    if fmt not in FORMATS:
        raise ModelFileError(f"unknown model format {fmt!r}; choose one of {', '.join(FORMATS)}")
    if not Path(path).exists():
        raise ModelFileError(f"{path}: no such file or folder")
    if fmt == "ict":
        return ict.load_ict(path, area=area, units=units)
    if fmt == "bfm2009":
        return bfm.load_bfm2009(path, landmarks=landmarks, units=units)
    if fmt == "bfm2017":
        return bfm.load_bfm2017(path, landmarks=landmarks, units=units)
    if fmt == "flame":
        return flame.load_flame(path, landmarks=landmarks, units=units)
    if fmt == "sfm":
        return sfm.load_sfm(path, blendshapes=blendshapes, landmarks=landmarks, units=units)
    return FaceModel.load(path)


def load_model(spec: str | None) -> FaceModel:
    """A model by name or path: None/"builtin" for the built-in model, "ict" for the shared
    ICT-FaceKit data (face area), otherwise an mi_face `.npz` file."""
    from .builtin import builtin_model

    if spec in (None, "", "builtin"):
        return builtin_model()
    if spec in ("ict", "ict-face", "ict-full"):
        from ..resources import shared_data_dir
        from .ict import load_ict_npz

        root = shared_data_dir()
        if root is None:
            raise ModelFileError("model 'ict' needs the shared data folder (set MI_FACE_DATA)")
        return load_ict_npz(root / "ict-facekit" / "ict_facekit_light.npz",
                            area=None if spec == "ict-full" else "full")
    return FaceModel.load(spec)
