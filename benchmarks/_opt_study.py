"""What the Opt studies share (`opt_effects.py`, `opt_settings.py`, `opt_convergence.py`,
`albedo_detail_effects.py`, `path_stage.py`): their command line, the model, the 240x240 camera
of `mi-face bench fit`, one `Fitter` for all cases and the HDR maps that light them."""

from __future__ import annotations

import argparse
from pathlib import Path


def study_parser(description: str, cases: int, spp: int) -> argparse.ArgumentParser:
    """The options every study takes (--model, --cases, --spp, -o); a study adds its own."""
    ap = argparse.ArgumentParser(description=description)
    ap.add_argument("--model", default="ict")
    ap.add_argument("--cases", type=int, default=cases)
    ap.add_argument("--spp", type=int, default=spp)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    return ap


def setup(model_name: str):
    """(model, camera, fitter, envmaps) for a study of `model_name`."""
    from mi_face.camera import Camera
    from mi_face.fitting import Fitter
    from mi_face.model.importers import load_model
    from mi_face.resources import envmap_files

    model = load_model(model_name)
    camera = Camera.from_fov(240, 240, 25)
    return model, camera, Fitter(model, camera), envmap_files()
