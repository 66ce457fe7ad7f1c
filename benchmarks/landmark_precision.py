"""How much of the face's geometry 68 landmarks of a given precision determine.

    python benchmarks/landmark_precision.py [--val benchmarks/results/mofa/val] [--images 40]
                                            [--noise 0 1 2 3 4] [--prior 1 2 4 8]

A MoFA encoder trained with the landmark surrogate learns the geometry mostly from landmarks,
and predicts them to a couple of pixels. This measures the geometry that landmarks of that
precision support: on the first `--images` images of a held-out corpus, the exact 2D landmarks
with Gaussian noise of `--noise` px per coordinate (one draw per image and level, from a fixed
seed) are fitted by the landmark stage of `mi-face fit` from the mean face, a MAP fit under the
model's prior that assumes a detection noise of `--prior` px (its `sigma_px`), and scored as
`mi-face eval` scores an encoder: geometric error after similarity alignment, split into the
identity's and the expression's part, against the mean face. The fits' own landmark error
(`landmark_px` of the encoder) is in the JSON. Writes results/landmark_precision_<model>.json
and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--val", type=Path, default=Path("benchmarks/results/mofa/val"))
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--noise", type=float, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--prior", type=float, nargs="+", default=[1, 2, 4, 8],
                    help="the detection noise (px) the landmark stage assumes (`sigma_px`; "
                         "mi-face fit: 2)")
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()

    from mi_face.camera import Camera
    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting.landmark_init import fit_landmarks
    from mi_face.metrics import geometric_error, landmark_error
    from mi_face.model.importers import load_model
    from mi_face.nets.evaluate import geometry_parts, mean_face_errors

    corpus = Corpus(args.val)
    m = corpus.manifest
    model = load_model(m["model"])
    camera = Camera.from_fov(m["size"], m["size"], m["fov_y_deg"])
    lay = model.layout()
    n = min(args.images, len(corpus))
    grid = [(s, p) for s in args.noise for p in args.prior]
    rows = {"mean face": [], **{cell: [] for cell in grid}}
    for i in range(n):
        b = corpus.get([i])
        pts, conf = b["landmarks"][0].astype(np.float64), b["confidence"][0]
        truth = lay.split(b["codes"][0].astype(np.float64))
        V_true = model.shape(truth.alpha, truth.delta)
        rows["mean face"].append(mean_face_errors(model, truth, V_true))
        for k, s in enumerate(args.noise):
            # One draw per image and noise level, shared by the priors it is fitted under.
            noisy = pts + np.random.default_rng([i, k]).normal(0.0, s, pts.shape)
            noise_px = float(np.linalg.norm(noisy - pts, axis=1)[conf > 0].mean())
            for p in args.prior:
                f = fit_landmarks(model, camera, noisy, conf, sigma_px=p, code=lay.default())
                V = model.shape(f.code.alpha, f.code.delta)
                parts = geometry_parts(model, f.code, truth, V_true)
                rows[s, p].append({
                    "geometric_mm": geometric_error(model, V, V_true),
                    "identity_mm": parts["identity_mm"], "expression_mm": parts["expression_mm"],
                    "noise_px": noise_px,
                    "landmark_px": landmark_error(model, camera, lay.join(f.code), V, pts,
                                                  conf)})
        print(f"  image {i + 1}/{n}: mean face {rows['mean face'][-1]['geometric_mm']:.2f} mm, "
              + ", ".join(f"noise {s:g} {rows[s, args.prior[0]][-1]['geometric_mm']:.2f} mm"
                          for s in args.noise), flush=True)

    def mean(cell, key):
        return float(np.mean([r[key] for r in rows[cell]]))

    base_mm = mean("mean face", "geometric_mm")
    summary = {"mean face": {k: mean("mean face", k)
                             for k in ("geometric_mm", "identity_mm", "expression_mm")},
               "fits": []}
    for s, p in grid:
        cell = {"noise": s, "sigma_px": p, **{k: mean((s, p), k) for k in (
            "geometric_mm", "identity_mm", "expression_mm", "noise_px", "landmark_px")}}
        cell["removed_share"] = 1 - cell["geometric_mm"] / base_mm
        summary["fits"].append(cell)
    result = {"model": model.name, "data": str(args.val), "images": n, "summary": summary,
              "rows": {"mean face": rows["mean face"],
                       "fits": [{"noise": s, "sigma_px": p, "rows": rows[s, p]}
                                for s, p in grid]}}
    atomic_write_text(args.output / f"landmark_precision_{m['model']}.json",
                      json.dumps(result, indent=1))
    mf = summary["mean face"]
    print(f"\n{model.name}, {n} images of {args.val}; mean face {base_mm:.2f} mm (identity "
          f"{mf['identity_mm']:.2f}, expression {mf['expression_mm']:.2f}). Per cell: "
          "geometric / identity / expression (mm), removed share\n")
    print("| landmark noise: px per coordinate (mean distance) | "
          + " | ".join(f"sigma_px {p:g}" for p in args.prior) + " |")
    print("|---" * (1 + len(args.prior)) + "|")
    fits = iter(summary["fits"])
    for s in args.noise:
        cells = [next(fits) for _ in args.prior]
        print(f"| {s:g} ({cells[0]['noise_px']:.2f}) | " + " | ".join(
            f"{c['geometric_mm']:.2f} / {c['identity_mm']:.2f} / {c['expression_mm']:.2f}, "
            f"{100 * c['removed_share']:.0f} %" for c in cells) + " |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
