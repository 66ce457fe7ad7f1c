"""The main job on built-in defaults: render and export the built-in face model, and
reconstruct a real photo.

Path-traced renders (Mitsuba) of the mean face and of random faces from the model's prior,
under a real HDR environment map when the shared data is present (else the code's SH light),
with meshes (PLY, OBJ), codes (JSON) and images (EXR linear, PNG sRGB) in the output folder;
then `mi-face fit` on scikit-image's public-domain astronaut (NASA's portrait of Eileen
Collins) into `astronaut/`: its face detected when the detector extra is installed, else from
the 68 landmarks shipped with mi_face (`mi_face/data/astronaut.pts`, dlib's predictor).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from .camera import Camera
from .data.images import auto_expose
from .fileio import atomic_write_text
from .resources import shared_data_dir

DEFAULT_ENVMAP = "studio_small_03_1k.hdr"


def default_environment():
    """The studio HDR map from the shared data, or None (then the code's SH light is used)."""
    from .integrators.path import Environment

    data = shared_data_dir()
    if data is None or not (data / "envmaps" / DEFAULT_ENVMAP).is_file():
        return None
    return Environment.from_file(data / "envmaps" / DEFAULT_ENVMAP)


def demo_codes(model, n_samples: int, seed: int):
    """The mean face (frontal) and `n_samples` prior samples at varied yaw."""
    layout = model.layout()
    rng = np.random.default_rng(seed)
    codes = [("mean", layout.default())]
    for i in range(n_samples):
        c = layout.default()
        c.alpha, c.delta, c.beta = model.sample(rng, scale=1.0, expression_scale=0.5)
        c.rotation = np.radians([rng.uniform(-8, 8), rng.uniform(-35, 35), rng.uniform(-5, 5)])
        codes.append((f"sample{i}", c))
    return codes


def run(out_dir, size: int = 256, spp: int = 64, n_samples: int = 3, seed: int = 0,
        progress=print) -> dict:
    """Render and export; returns a summary (also written as summary.json)."""
    from .data.images import write_exr, write_png
    from .integrators import path
    from .model.builtin import builtin_model

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model = builtin_model()
    progress(f"model: {model.name}, {model.n_vertices} vertices, {model.n_id}/{model.n_exp}/"
             f"{model.n_alb} modes ({time.perf_counter() - t0:.1f} s)")
    env = default_environment()
    progress(f"lighting: {DEFAULT_ENVMAP if env is not None else 'SH light of the code'}")
    camera = Camera.from_fov(size, size, fov_y_deg=25.0)
    layout = model.layout()
    renders, files = [], []
    for name, code in demo_codes(model, n_samples, seed):
        t = time.perf_counter()
        img = path.render(path.face_scene(model, code, camera, env, spp=spp))
        dt = time.perf_counter() - t
        write_exr(out / f"{name}.exr", img)
        write_png(out / f"{name}.png", auto_expose(img))
        V = model.shape(code.alpha, code.delta)
        model.export_mesh(out / f"{name}.ply", V, model.albedo(code.beta))
        model.export_mesh(out / f"{name}.obj", V, model.albedo(code.beta))
        layout.save(code, out / f"{name}.code.json")
        renders.append(img)
        files += [f"{name}.{ext}" for ext in ("exr", "png", "ply", "obj", "code.json")]
        progress(f"  {name}: path traced {size}x{size} at {spp} spp in {dt:.2f} s")
    write_png(out / "contact_sheet.png", auto_expose(np.concatenate(renders, axis=1)))
    files.append("contact_sheet.png")
    photo = reconstruct_astronaut(model, out / "astronaut", progress)
    if photo:
        files += [f"astronaut/{f}" for f in photo["files"] + ["fit.json", "astronaut.png"]]
    summary = {"model": model.name, "vertices": model.n_vertices, "size": size, "spp": spp,
               "lighting": DEFAULT_ENVMAP if env is not None else "sh", "files": files,
               "astronaut": None if not photo else photo["landmarks_from"],
               "seconds": round(time.perf_counter() - t0, 2)}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    progress(f"wrote {len(files) + 1} files to {out} in {summary['seconds']} s")
    return summary


def reconstruct_astronaut(model, out: Path, progress=print) -> dict | None:
    """Fit `model` to the astronaut photo into `out`; None (with a line) without
    scikit-image, which ships the photo."""
    try:
        import skimage.data
    except ImportError:
        progress("astronaut: skipped (the photo ships with scikit-image: pip install "
                 "scikit-image)")
        return None
    from importlib.resources import files

    from .data.color import srgb_to_linear
    from .data.images import write_png
    from .data.landmarks2d import read_landmarks
    from .errors import MiFaceError
    from .fitting import FitSettings, Observation, fit, write_outputs
    from .fitting.inputs import detected_people, detector_correspondence, fit_detector

    image = srgb_to_linear(skimage.data.astronaut() / 255.0).astype(np.float32)
    camera = Camera.from_fov(image.shape[1], image.shape[0], 25.0)
    try:  # as `mi-face fit` detects (the detector it would choose), else the shipped points
        det = fit_detector("auto", model)
        [(_, obs)] = detected_people([Observation(image)], ["astronaut"], det, 0,
                                     progress=lambda m: None,
                                     correspondence=detector_correspondence(model, det))
        source = f"detected ({det.name})"
    except MiFaceError:
        pts, conf = read_landmarks(files("mi_face.data") / "astronaut.pts")
        obs = [Observation(image, pts, conf)]
        source = "shipped with mi_face (mi_face/data/astronaut.pts)"
    progress(f"astronaut: landmarks {source}")
    t = time.perf_counter()
    settings = FitSettings()
    result = fit(model, camera, obs, settings, progress=lambda m: None)
    out.mkdir(parents=True, exist_ok=True)
    write_png(out / "astronaut.png", image)
    summary = write_outputs(out, model, camera, obs, result, ["astronaut"], settings)
    progress(f"astronaut: fitted ({', '.join(settings.stages)}) in "
             f"{time.perf_counter() - t:.1f} s -> {out}")
    return {**summary, "landmarks_from": source}

