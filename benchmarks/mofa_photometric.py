"""Which part of a MoFA encoder's prediction costs its photometric error.

    python benchmarks/mofa_photometric.py [--checkpoint CHECKPOINT ...] [--images 40]
                                          [--data benchmarks/results/mofa/val]

The photometric error of `mi-face eval` (mean RGB L2 over the true face mask between the image
and the raster of the code) of the predicted code, and of the predicted code with the true
value of one group of parts swapped in: the pose; the shape (identity and expression); pose and
shape, which fix where every pixel of the face lands; albedo and light, which fix its colour;
and of the true code itself: 0 on a raster corpus (its images are that raster), the model error
of the SH-Lambertian image formation on a path-traced one. Albedo and light are swapped
together only: each alone is ambiguous (a brighter albedo under a dimmer light). Writes
results/mofa_photometric_<model>[_raster].json and prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

SWAPS = {  # row -> the parts of the true code swapped into the prediction
    "prediction": (),
    "true pose": ("rotation", "translation"),
    "true shape (identity, expression)": ("alpha", "delta"),
    "true pose and shape": ("rotation", "translation", "alpha", "delta"),
    "true albedo and light": ("beta", "gamma"),
    "true code": ("alpha", "delta", "beta", "rotation", "translation", "gamma"),
}


def swapped_errors(model, camera, corpus, encoder, n: int) -> dict:
    """Row -> mean photometric error over the first n images."""
    from mi_face.metrics import photometric_error
    from mi_face.nets.evaluate import predicted_batches

    lay = model.layout()
    errors = {row: [] for row in SWAPS}
    for b, X, _ in predicted_batches(encoder, corpus, n):
        for j, x in enumerate(X):
            pred, truth = lay.split(x), lay.split(b["codes"][j].astype(np.float64))
            for row, parts in SWAPS.items():
                c = dataclasses.replace(pred, **{p: getattr(truth, p) for p in parts})
                errors[row].append(photometric_error(
                    model, camera, lay.join(c), model.shape(c.alpha, c.delta), b["images"][j],
                    b["masks"][j]))
    return {row: float(np.mean(v)) for row, v in errors.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, nargs="+",
                    default=[Path("benchmarks/results/mofa_ict_encoder_run_xz128k.pt")])
    ap.add_argument("--data", type=Path, default=Path("benchmarks/results/mofa/val"))
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()

    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.nets.train import load_encoder

    corpus = Corpus(args.data)
    n = min(args.images, len(corpus))
    runs = {}
    for path in args.checkpoint:
        encoder, model, camera, cfg = load_encoder(path)
        runs[Path(cfg.out).name] = swapped_errors(model, camera, corpus, encoder, n)
    manifest = corpus.manifest
    raster = "_raster" if manifest.get("renderer") == "raster" else ""
    atomic_write_text(args.output / f"mofa_photometric_{manifest['model']}{raster}.json",
                      json.dumps({"data": str(args.data), "images": n, "runs": runs}, indent=1))
    names = list(runs)
    print(f"\nphotometric error, {n} images of {args.data}\n")
    print("| code | " + " | ".join(names) + " |")
    print("|---|" + "---|" * len(names))
    for row in SWAPS:
        print(f"| {row} | " + " | ".join(f"{runs[r][row]:.3f}" for r in names) + " |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
