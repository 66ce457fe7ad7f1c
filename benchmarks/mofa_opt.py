"""MoFA + Opt against Opt from landmarks on held-out synthetic images (issue: "encoder + Opt is
at least as good as Opt from landmarks, in a fraction of its time").

    python benchmarks/mofa_opt.py [--checkpoint benchmarks/results/mofa_ict_encoder_run_xz128k.pt]
                                  [--val benchmarks/results/mofa/val] [--images 20] [--tag TAG]

On the first `--images` images of a held-out corpus (path traced, with their exact 2D
landmarks), one after another in one process: the encoder alone; the encoder's prediction as
the start of Opt (`mi-face fit --init CHECKPOINT --stages opt`) at the default 5 and at 2
Gauss-Newton iterations; the encoder's prediction as the start of the landmark stage (warm:
no pose search) alone and followed by Opt at 2 and 5 iterations (`fit --init CHECKPOINT
--stages landmarks,opt`); and the landmark stage from the mean face alone and followed by Opt
(`--stages landmarks,opt`, the pipeline without an encoder). Scored as `mi-face bench fit`
scores (geometric error after similarity alignment, split into the identity's and the
expression's part as `mi-face eval` splits it, photometric error over the true mask, landmark
error) next to the mean-face baseline; time per image is the median (the first image also
compiles). Writes results/mofa_opt_<model>[_TAG].json and prints the table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

# The Opt these results were measured with (before Opt's visibility-aware shading, robust
# weights and skin-colour detail, docs/notes/fitting-log.md): pass --current-opt to measure with
# today's default instead.
MEASURED_OPT = {"visibility": "off", "robust": False, "albedo_detail": 0}

def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path,
                    default=Path("benchmarks/results/mofa_ict_encoder_run_xz128k.pt"))
    ap.add_argument("--val", type=Path, default=Path("benchmarks/results/mofa/val"))
    ap.add_argument("--images", type=int, default=20)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    ap.add_argument("--tag", default="", help="appended to the JSON's name (keeps other results)")
    ap.add_argument("--current-opt", action="store_true",
                    help="Opt at today's defaults instead of the measured one")
    args = ap.parse_args()
    opt_settings = {} if args.current_opt else MEASURED_OPT

    import torch

    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting import FitSettings, Fitter, Observation
    from mi_face.metrics import geometric_error, landmark_error, photometric_error
    from mi_face.nets.evaluate import geometry_parts, mean_face_errors
    from mi_face.nets.train import load_encoder
    def fit_settings(stages, **opt):  # every Opt row alike
        return FitSettings(stages=stages).with_opt(**opt_settings, **opt)

    encoder, model, camera, _ = load_encoder(args.checkpoint)
    fitter = Fitter(model, camera)
    lay = model.layout()
    corpus = Corpus(args.val)
    n = min(args.images, len(corpus))
    methods = {"encoder alone": None,
               "encoder + Opt (5 iterations)": fit_settings(stages=("opt",)),
               "encoder + Opt (2 iterations)": fit_settings(stages=("opt",), iterations=2),
               "encoder + landmarks": fit_settings(stages=("landmarks",)),
               "encoder + landmarks + Opt (2 iterations)":
                   fit_settings(stages=("landmarks", "opt"), iterations=2),
               "encoder + landmarks + Opt (5 iterations)":
                   fit_settings(stages=("landmarks", "opt")),
               "landmarks": fit_settings(stages=("landmarks",)),
               "landmarks + Opt (5 iterations)": fit_settings(stages=("landmarks", "opt"))}
    rows = {k: [] for k in ("baseline", *methods)}
    for i in range(n):
        b = corpus.get([i])
        image, pts, conf, mask = b["images"][0], b["landmarks"][0], b["confidence"][0], \
            b["masks"][0]
        truth = lay.split(b["codes"][0].astype(np.float64))
        V_true = model.shape(truth.alpha, truth.delta)
        rows["baseline"].append(mean_face_errors(model, truth, V_true))
        t0 = time.perf_counter()
        with torch.no_grad():
            x_enc = encoder(torch.from_numpy(image).permute(2, 0, 1)[None].contiguous())
        x_enc = x_enc.double().numpy()
        encoder_s = time.perf_counter() - t0
        for name, settings in methods.items():
            if settings is None:
                x, seconds = x_enc[0], encoder_s
            else:
                init = x_enc if name.startswith("encoder") else None
                r = fitter.fit([Observation(image, pts, conf.copy())],
                        settings, init=init, progress=lambda m: None)
                x = r.x[0]
                seconds = r.log[-1]["seconds"] + (encoder_s if init is not None else 0.0)
            c = lay.split(x)
            V = model.shape(c.alpha, c.delta)
            parts = geometry_parts(model, c, truth, V_true)  # as `mi-face eval` splits it
            rows[name].append({
                "geometric_mm": geometric_error(model, V, V_true),
                "identity_mm": parts["identity_mm"], "expression_mm": parts["expression_mm"],
                "photometric": photometric_error(model, camera, x, V, image, mask),
                "landmark_px": landmark_error(model, camera, x, V, pts, conf),
                "seconds": seconds})
        print(f"  image {i + 1}/{n}: " + ", ".join(
            f"{k} {v[-1]['geometric_mm']:.2f} mm" for k, v in rows.items()), flush=True)

    def mean(name, key):
        return float(np.mean([r[key] for r in rows[name]]))

    base = mean("baseline", "geometric_mm")
    summary = {"baseline_mm": base, "baseline_identity_mm": mean("baseline", "identity_mm"),
               "baseline_expression_mm": mean("baseline", "expression_mm")}
    for name in methods:
        g = mean(name, "geometric_mm")
        summary[name] = {"geometric_mm": g, "removed_share": 1 - g / base,
                         "identity_mm": mean(name, "identity_mm"),
                         "expression_mm": mean(name, "expression_mm"),
                         "photometric": mean(name, "photometric"),
                         "landmark_px": mean(name, "landmark_px"),
                         "seconds": float(np.median([r["seconds"] for r in rows[name]]))}
    result = {"model": model.name, "checkpoint": str(args.checkpoint), "images": n,
              "summary": summary, "rows": rows}
    tag = f"_{args.tag}" if args.tag else ""
    atomic_write_text(args.output / f"mofa_opt_{corpus.manifest['model']}{tag}.json",
                      json.dumps(result, indent=1))
    print(f"\n{model.name}, {n} held-out images of {args.val}\n")
    print("| start, method | geometric (mm) | removed vs mean face | identity (mm) | "
          "expression (mm) | photometric | landmarks (px) | time / image (median) |")
    print("|---|---|---|---|---|---|---|---|")
    print(f"| mean face (baseline) | {base:.2f} | - | {summary['baseline_identity_mm']:.2f} | "
          f"{summary['baseline_expression_mm']:.2f} | - | - | - |")
    for name in methods:
        s = summary[name]
        print(f"| {name} | {s['geometric_mm']:.2f} | {100 * s['removed_share']:.0f} % | "
              f"{s['identity_mm']:.2f} | {s['expression_mm']:.2f} | "
              f"{s['photometric']:.3f} | {s['landmark_px']:.1f} | "
              f"{1e3 * s['seconds']:.0f} ms |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
