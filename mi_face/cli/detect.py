"""`mi-face detect`: faces and their 68 (and dense) landmarks in photos, as .pts / JSON and an
overlay."""

from __future__ import annotations

import json

from ..fileio import output_folder
from .common import print_json


def register(sub) -> None:
    d = sub.add_parser("detect", help="detect faces and their 68 iBUG landmarks "
                       "(pip install mi_face[detect])")
    d.add_argument("images", nargs="+", help="photos (PNG, JPEG, PPM, ...)")
    d.add_argument("--detector", default="dlib", help="the face detector: dlib, or mediapipe "
                   "(478 dense points too, in the JSON)")
    d.add_argument("-o", "--output", required=True, help="output folder: NAME.face<k>.pts and "
                   ".json per face, NAME_detect.png, detect.json")
    d.add_argument("--overwrite", action="store_true", help="replace an output folder that "
                   "already holds files")
    d.add_argument("--json", action="store_true", help="print detect.json to stdout")
    d.set_defaults(func=cmd_detect)


# Photos are detected with their longer side at most this (px): the detectors work on smaller
# copies anyway, and an 8000 px photo read whole took 5.1 GB; the points are reported in the
# photo's own pixels.
DETECT_READ_PX = 4096


def cmd_detect(args) -> int:
    from ..data.images import read_image_bounded, write_png
    from ..data.landmarks2d import write_pts
    from ..detect import detector
    from ..detect.overlay import detection_overlay
    from ..fileio import atomic_write_text, output_names
    from ..fitting.inputs import MIN_FACE_PX

    with output_folder(args.output, args.overwrite) as out:
        det = detector(args.detector)
        report = []
        for path, name in zip(args.images, output_names(args.images), strict=True):
            image, scale = read_image_bounded(path, DETECT_READ_PX)
            found = det.detect(image)  # at the read size, for the overlay
            faces = [f.scaled(1 / scale) for f in found]
            entry = {"image": str(path), "size": [round(image.shape[1] / scale),
                                                  round(image.shape[0] / scale)],
                     "faces": []}
            for k, f in enumerate(faces):
                stem = f"{name}.face{k}"
                write_pts(out / f"{stem}.pts", f.landmarks)
                face = {"box": list(f.box), "score": f.score, "size_px": f.size,
                        "fittable": f.size >= MIN_FACE_PX, "landmarks": f.landmarks.tolist(),
                        "confidence": f.confidence.tolist(),
                        **({"dense": f.dense.tolist()} if f.dense is not None else {})}
                atomic_write_text(out / f"{stem}.json", json.dumps(face, indent=1))
                entry["faces"].append({"file": f"{stem}.pts", **{
                    k_: v for k_, v in face.items() if k_ not in ("landmarks", "dense")}})
            # the overlay is an sRGB picture already: written as it is, not re-encoded
            write_png(out / f"{name}_detect.png", _linear(detection_overlay(
                image, found, MIN_FACE_PX * scale)))
            report.append(entry)
            if not args.json:
                print(f"{path}: {len(faces)} face(s)" + "".join(
                    f"; face {k}: {f.size:.0f} px, score {f.score:.2f}"
                    for k, f in enumerate(faces)))
        atomic_write_text(out / "detect.json", json.dumps(report, indent=1))
    if args.json:
        print_json(report)
    return 0


def _linear(srgb8):
    from ..data.color import encoded_to_linear

    return encoded_to_linear(srgb8)
