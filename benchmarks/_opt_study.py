"""What the Opt studies share (`opt_effects.py`, `opt_settings.py`, `albedo_detail_effects.py`):
the model, the 240x240 camera of `mi-face bench fit`, one `Fitter` for all cases and the HDR
maps that light them."""

from __future__ import annotations


def setup(model_name: str):
    """(model, camera, fitter, envmaps) for a study of `model_name`."""
    from mi_face.camera import Camera
    from mi_face.fitting import Fitter
    from mi_face.model.importers import load_model
    from mi_face.resources import envmap_files

    model = load_model(model_name)
    camera = Camera.from_fov(240, 240, 25)
    return model, camera, Fitter(model, camera), envmap_files()
