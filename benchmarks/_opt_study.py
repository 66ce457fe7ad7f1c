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


def environment_cases(model, camera, envmaps, count: int, spp: int) -> list:
    """(case, raster, inner) per case: a path-traced case with the HDR map behind the face
    (`make_case(background_kind="environment")`, one random stream from seed 0), the same
    face by mi_face's raster reference over the same background (the control image with no
    model error), and the case's inner-face mask."""
    import numpy as np

    from mi_face.data.synthetic import make_case
    from mi_face.integrators.render import render_image
    from mi_face.metrics import inner_face_mask

    rng, cases = np.random.default_rng(0), []
    for i in range(count):
        c = make_case(model, camera, rng, envmaps, spp=spp, background_kind="environment")
        raster = np.where(c.mask[..., None], render_image(model, c.code, camera, "raster"),
                          c.image).astype(np.float32)
        cases.append((c, raster, inner_face_mask(model, c.vertices)))
        print(f"  case {i + 1}/{count} rendered ({c.light})", flush=True)
    return cases


def write_study(path: Path, result: dict, table) -> None:
    """Writes a study's result as JSON (atomically) and prints its table."""
    import json

    from mi_face.fileio import atomic_write_text

    atomic_write_text(path, json.dumps(result, indent=1))
    print()
    print(table(result))
