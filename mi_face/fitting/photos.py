"""Fitting photos: the people of some photos (`read_people`), the fits of one run's people
(`fit_people`) and a batch of photos, one person or more per image, in one process
(`fit_each`, `mi-face fit --each`).

`fit_people` fits each person (output names, observations) of one camera and writes their
files into one folder: `fit.json` for one person, else `NAME.fit.json` per person and a
`fit.json` listing them; a person whose fit is refused is reported and left out, unless it is
the only one. `fit_each` does that for every image of a batch into `OUT/NAME/`, with a
progress bar, `summary.csv` / `summary.json` (one row per face: image, face, status, landmark
RMS, and seconds: the whole image and its reading, detection, stages and writing) and
`contact_sheet.png` (input | overlay | render per fitted face); the solvers
and compiled kernels are kept between images of one size.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import time
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..data.images import IMAGE_SUFFIXES, area_resize, read_image
from ..errors import LandmarkError, MiFaceError
from ..fileio import atomic_write_text, output_names
from .pipeline import FitSettings, Fitter, write_outputs
from .stages import STAGES

TILE_PX = 160


def read_people(images: list, landmark_files: list | None, detector, model,
                face: int | None = None, fov_y_deg: float | None = None,
                max_size: int | None = None, progress=print) -> tuple[list, Camera]:
    """The people of photos fitted together, and their camera: one person (all the images)
    with the given landmark files, else the detected faces (`inputs.detected_people`: every
    face of one image, or face `face` of each of several), a dense detector's points at the
    model's correspondence. Output names come from the files (`fileio.output_names`); photos
    reduced to `max_size` are reported through `progress`."""
    from .inputs import detected_people, detector_correspondence, read_observations

    observations, camera, scales = read_observations(images, landmark_files, fov_y_deg,
                                                     max_size)
    for path, scale in zip(images, scales, strict=True):
        if scale != 1.0:
            progress(f"{path}: fitted at {camera.width}x{camera.height} (scale {scale:.3g}); "
                     "the outputs are at that size")
    names = output_names(images)
    if landmark_files:
        return [(names, observations)], camera
    return detected_people(observations, names, detector, face, progress=progress,
                           correspondence=detector_correspondence(model, detector)), camera


def fit_people(fitter: Fitter, people: list, settings: FitSettings, out: Path,
               init=None, progress=print) -> tuple[list[dict], list[str]]:
    """Fit and write every person (see the module docstring); (summaries, names not fitted).
    `init(observations)` gives the start codes, e.g. an encoder's prediction."""
    summaries, failed = [], []
    for names, person in people:
        if len(people) > 1:
            progress(f"{names[0]}:")
        try:
            person_fitter, focal = fitter, None
            if settings.fit_focal:
                person_fitter, focal = _with_fitted_focal(fitter, person, settings, progress)
            result = person_fitter.fit(person, dataclasses.replace(settings, fit_focal=False),
                                       init=None if init is None else init(person),
                                       progress=progress)
        except LandmarkError as e:
            if len(people) == 1:
                raise
            progress(f"  {names[0]} not fitted: {e}")
            failed.append(names[0])
            continue
        if focal is not None:
            result.log.insert(0, focal)
        summary = write_outputs(out, fitter.model, person_fitter.camera, person, result, names,
                                settings, "fit.json" if len(people) == 1 else
                                f"{names[0]}.fit.json")
        summaries.append(summary)
    if len(people) > 1:
        if not summaries:
            raise LandmarkError(f"no face could be fitted ({', '.join(failed)})")
        atomic_write_text(out / "fit.json", json.dumps({"faces": summaries,
                                                        "not_fitted": failed}, indent=1))
    return summaries, failed


def _with_fitted_focal(fitter: Fitter, person: list, settings: FitSettings, progress):
    """A Fitter at the camera whose focal length the person's landmarks fit
    (`landmark_init.fit_focal`, from the fitter's camera), and the log entry that says so."""
    from .landmark_init import fit_focal

    if not all(o.has_landmarks for o in person):
        raise MiFaceError("--fit-focal fits the focal length to the landmarks; these images "
                          "have none")
    t0 = time.perf_counter()
    camera, info = fit_focal(fitter.model, fitter.camera,
                             [(o.landmarks, o.confidence, o.dense) for o in person],
                             settings.sigma_px)
    seconds = time.perf_counter() - t0
    progress(f"  focal length: {info['f_px']:.0f} px ({info['fov_y_deg']:.1f} degrees "
             f"vertical; started at {info['f0_px']:.0f} px) ({seconds:.2f} s)")
    return Fitter(fitter.model, camera), {"stage": "focal", **info, "seconds": seconds}


def image_files(paths: list) -> list[Path]:
    """The image files among `paths`, folders expanded to their images (sorted)."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES)
        else:
            out.append(p)
    return out


def fit_each(paths: list, out: Path, model, settings: FitSettings, landmark_files=None,
             detector=None, face: int | None = None, fov_y_deg: float | None = None,
             max_size: int | None = None, progress=print, show_bar: bool = True,
             init=None) -> dict:
    """Fit every image of `paths` (files or folders) as other people (see the module
    docstring); returns the summary written as summary.json. `init(observations, camera)`
    gives a person's start codes (an encoder's prediction: `mi-face fit --each --init`)."""
    from tqdm import tqdm

    from .inputs import MAX_FIT_PX, detected_people, detector_correspondence, read_observations

    files = image_files(paths)
    if not files:
        raise MiFaceError("no image files to fit")
    if landmark_files and len(landmark_files) != len(files):
        raise MiFaceError(f"{len(files)} images but {len(landmark_files)} landmark files")
    correspondence = None if landmark_files else detector_correspondence(model, detector)
    fitters: dict[Camera, Fitter] = {}
    rows, tiles = [], []
    names = output_names(files)
    bar = tqdm(total=len(files), unit="image", disable=not show_bar, leave=False)
    for i, (path, name) in enumerate(zip(files, names, strict=True)):
        t0 = time.perf_counter()
        try:
            (obs,), camera, _ = read_observations(
                [path], [landmark_files[i]] if landmark_files else None, fov_y_deg,
                MAX_FIT_PX if max_size is None else max_size)
            t_read = time.perf_counter()
            people = [([name], [obs])] if landmark_files else \
                detected_people([obs], [name], detector, face, progress=progress,
                                correspondence=correspondence)
            t_detect = time.perf_counter()
            if camera not in fitters:
                fitters[camera] = Fitter(model, camera)
            fitter = fitters[camera]
            folder = out / name
            folder.mkdir(parents=True, exist_ok=True)
            summaries, failed = fit_people(
                fitter, people, settings, folder, progress=lambda m: None,
                init=None if init is None else (lambda person, cam=camera: init(person, cam)))
        except MiFaceError as e:
            rows.append({"image": str(path), "face": "", "status": f"not fitted: {e}",
                         "landmark_rms_px": "", "seconds": round(time.perf_counter() - t0, 3)})
            progress(f"{path}: not fitted: {e}")
            bar.update()
            continue
        seconds = round(time.perf_counter() - t0, 3)
        timing = {"read_seconds": round(t_read - t0, 3),
                  "detect_seconds": round(t_detect - t_read, 3)}
        landmarks = {names_k[0]: person[0].landmarks for names_k, person in people}
        for s in summaries:
            face_name = s["images"][0]
            rms = next(e["landmark_rms_px"][0] for e in s["log"] if e["stage"] == "landmarks") \
                if "landmarks" in settings.stages else ""
            stages = {f"{e['stage']}_seconds": round(e["seconds"], 3) for e in s["log"]}
            rows.append({"image": str(path), "face": face_name, "status": "fitted",
                         "landmark_rms_px": rms, "seconds": seconds, **timing,
                         **{f"{st}_seconds": stages.get(f"{st}_seconds", "")
                            for st in STAGES},
                         "fit_seconds": stages.get("total_seconds", "")})
            tiles.append(_tile_row(folder, face_name, obs.image, landmarks[face_name]))
        rows += [{"image": str(path), "face": f, "status": "not fitted", "landmark_rms_px": "",
                  "seconds": seconds} for f in failed]
        bar.update()
    bar.close()
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(dict.fromkeys(k for r in rows for k in r)))
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(out / "summary.csv", buf.getvalue())
    summary = {"images": len(files), "faces_fitted": sum(r["status"] == "fitted" for r in rows),
               "rows": rows}
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=1))
    if tiles:
        from ..data.images import write_png

        write_png(out / "contact_sheet.png", np.concatenate(tiles, 0))
    return summary


def _tile_row(folder: Path, name: str, image: np.ndarray, landmarks: np.ndarray) -> np.ndarray:
    """input | overlay | raster render of one fitted face, each cropped to the face (its
    landmarks' box, doubled) and TILE_PX square (linear RGB)."""
    H, W = image.shape[:2]
    centre = (landmarks.min(0) + landmarks.max(0)) / 2
    half = max(1.0, float((landmarks.max(0) - landmarks.min(0)).max()))
    x0, y0 = np.clip(np.floor(centre - half), 0, [W - 1, H - 1]).astype(int)
    x1, y1 = np.clip(np.ceil(centre + half), [x0 + 1, y0 + 1], [W, H]).astype(int)
    row = []
    for img in (image, read_image(folder / f"{name}_overlay.png"),
                read_image(folder / f"{name}_raster.png")):
        row.append(area_resize(img[y0:y1, x0:x1], TILE_PX, TILE_PX))
    return np.concatenate(row, 1)
