"""How well mi_face reads the pretrained face generator's faces (StyleRig's first question).

    python benchmarks/generator_reading.py [--samples 64] [--encoders A.pt B.pt ...]

StyleRig (thesis ch. 7) trains RigNet through a fixed face reconstruction of the generator's
images; mi_face's is its MoFA encoder. Per prior latent (seed 0) of `nets.generator`'s
DCGAN: its 64x64 face, upsampled 4x (bilinear); whether the detector finds it; and for each
encoder (`mi-face fit --init`'s framing) its 68 landmarks' error against the detector's
(NME: mean distance over the square root of the detector's landmark box), next to the error
of the landmark stage (the model fitted to the detected points) on the same faces. The
encoder was trained on rendered ICT faces at 240 px; the generator draws DigiFace1M's
rendered faces at 64. Writes results/generator_reading.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--detector", default="dlib")
    ap.add_argument("--encoders", nargs="+", type=Path, default=[
        RESULTS / "mofa_ict_encoder_run_xz128k.pt", RESULTS / "mofa_ict_encoder_mixed_300w.pt",
        RESULTS / "mofa_ict_encoder_generator.pt"])
    ap.add_argument("--output", type=Path, default=RESULTS / "generator_reading.json")
    args = ap.parse_args()


    from mi_face.bench.real import box_nme, stage_landmarks_2d
    from mi_face.camera import Camera
    from mi_face.detect import detector
    from mi_face.fitting.inputs import detected_observation
    from mi_face.fitting.landmark_init import fit_landmarks_robust
    from mi_face.fitting.problem import Observation
    from mi_face.model.importers import load_model
    from mi_face.nets.generator import DETECTION_UPSAMPLE, for_detection, latents, load_generator
    from mi_face.nets.inference import Encoder

    t0 = time.perf_counter()
    model = load_model("ict")
    det = detector(args.detector)
    net = load_generator()
    images = for_detection(net(latents(args.samples, 0)))
    size = images.shape[1]
    camera = Camera.from_fov(size, size, 25.0)
    encoders = {p.stem: Encoder(p) for p in args.encoders}
    found, rows = 0, []
    for image in images:
        faces = det.detect(image)
        if not faces:
            continue
        found += 1
        obs = detected_observation(Observation(image), faces[0], None)
        truth = faces[0].landmarks
        row = {}
        lay = model.layout()
        for name, enc in encoders.items():
            x = enc.predict(model, camera, [obs]).codes[0]
            c = lay.split(x)
            V = model.shape(c.alpha, c.delta)
            row[name] = box_nme(stage_landmarks_2d(model, camera, x, V, truth), truth)
        try:
            f = fit_landmarks_robust(model, camera, truth, obs.confidence)
            x = lay.join(f.code)
            V = model.shape(f.code.alpha, f.code.delta)
            row["landmark stage"] = box_nme(stage_landmarks_2d(model, camera, x, V, truth),
                                            truth)
        except Exception:  # noqa: BLE001 - counted as a miss of the landmark stage
            row["landmark stage"] = None
        rows.append(row)
    names = [*encoders, "landmark stage"]
    summary = {n: float(np.mean([r[n] for r in rows if r[n] is not None])) if rows else None
               for n in names}
    result = {"samples": args.samples, "detector": det.name, "found": found,
              "upsample": DETECTION_UPSAMPLE, "nme_to_detector": summary, "rows": rows,
              "seconds": time.perf_counter() - t0}
    args.output.write_text(json.dumps(result, indent=1))
    print(table(result))
    print(f"wrote {args.output}")
    return 0


def table(result: dict) -> str:
    lines = [f"{result['found']} of {result['samples']} generated faces found by "
             f"{result['detector']} (upsampled {result['upsample']}x)", "",
             "| reads the face | 68-point NME to the detector's |", "|---|---|"]
    for name, v in result["nme_to_detector"].items():
        lines.append(f"| {name} | {'-' if v is None else f'{100 * v:.2f} %'} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
