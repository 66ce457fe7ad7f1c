"""What of the identity a MoFA encoder predicts, mode by mode, and what of it the metric sees.

    python benchmarks/mofa_identity.py [--checkpoint CHECKPOINT ...] [--images 80]
                                       [--data benchmarks/results/mofa/val]

For the first `--modes` identity modes: how far one prior standard deviation of the mode moves
the face over the evaluated area, before and after the similarity alignment of the geometric
error (a mode the alignment removes, such as overall size, costs the metric nothing); and per
checkpoint, the correlation between the predicted and the true coefficient over the images and
the slope of the prediction on the truth (1: the mode is predicted in full, 0: the prediction
does not follow it), plus the RMS of the predicted and of the true coefficients. Writes
results/mofa_identity_<model>[_raster].json and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def predictions(encoder, lay, corpus, n: int):
    """(predicted, true) identity coefficients (n, n_id) of the first n corpus images."""
    from mi_face.nets.evaluate import predicted_batches

    P, T = [], []
    for b, X, _ in predicted_batches(encoder, corpus, n):
        P += [lay.split(x).alpha for x in X]
        T += [lay.split(c.astype(np.float64)).alpha for c in b["codes"]]
    return np.array(P), np.array(T)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, nargs="+",
                    default=[Path("benchmarks/results/mofa_ict_encoder_run_y.pt")])
    ap.add_argument("--data", type=Path, default=Path("benchmarks/results/mofa/val"))
    ap.add_argument("--images", type=int, default=80)
    ap.add_argument("--modes", type=int, default=8)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()

    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting.benchmark import geometric_error
    from mi_face.nets.train import load_encoder

    corpus = Corpus(args.data)
    n = min(args.images, len(corpus))
    runs = {}
    model = None
    for path in args.checkpoint:
        encoder, model, _, cfg = load_encoder(path)
        lay = model.layout()
        P, T = predictions(encoder, lay, corpus, n)
        runs[Path(cfg.out).name] = {
            "correlation": [float(np.corrcoef(P[:, k], T[:, k])[0, 1]) for k in range(P.shape[1])],
            "slope": [float(np.polyfit(T[:, k], P[:, k], 1)[0]) for k in range(P.shape[1])],
            "predicted_rms": float(np.sqrt(np.mean(P ** 2))),
            "true_rms": float(np.sqrt(np.mean(T ** 2)))}
    n_id, n_exp = model.n_id, model.n_exp
    face = model.regions.get("face", np.ones(model.n_vertices, bool))
    V0 = model.shape(np.zeros(n_id), np.zeros(n_exp))
    modes = []
    for k in range(min(args.modes, n_id)):
        a = np.zeros(n_id)
        a[k] = 1.0
        V = model.shape(a, np.zeros(n_exp))
        modes.append({"mode": k,
                      "moves_mm": float(np.linalg.norm(V[face] - V0[face], axis=1).mean()),
                      "moves_after_alignment_mm": geometric_error(model, V0, V)})
    result = {"model": model.name, "data": str(args.data), "images": n, "modes": modes,
              "runs": runs}
    raster = "_raster" if corpus.manifest.get("renderer") == "raster" else ""
    atomic_write_text(args.output / f"mofa_identity_{corpus.manifest['model']}{raster}.json",
                      json.dumps(result, indent=1))
    names = list(runs)
    print(f"\n{model.name}, {n} images of {args.data}; per run: correlation / slope\n")
    print("| identity mode | 1 sigma moves the face (mm) | after similarity alignment (mm) | "
          + " | ".join(names) + " |")
    print("|---|---|---|" + "---|" * len(names))
    for m in modes:
        k = m["mode"]
        cells = [f"{runs[r]['correlation'][k]:.2f} / {runs[r]['slope'][k]:.2f}" for r in names]
        print(f"| {k} | {m['moves_mm']:.2f} | {m['moves_after_alignment_mm']:.2f} | "
              + " | ".join(cells) + " |")
    k_rest = slice(args.modes, None)
    print(f"| modes >= {args.modes} (mean correlation) | | | " + " | ".join(
        f"{np.mean(runs[r]['correlation'][k_rest]):.2f}" for r in names) + " |")
    print("| RMS predicted / true | | | " + " | ".join(
        f"{runs[r]['predicted_rms']:.2f} / {runs[r]['true_rms']:.2f}" for r in names) + " |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
