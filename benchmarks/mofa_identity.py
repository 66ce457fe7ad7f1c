"""What of the identity a MoFA encoder predicts, mode by mode, and what of it the metric sees.

    python benchmarks/mofa_identity.py [--checkpoint CHECKPOINT ...] [--images 80]
                                       [--data benchmarks/results/mofa/val] [--tag TAG]
                                       [--scales 1 1.25 1.5 2] [--swap 8 20 40]

For the first `--modes` identity modes: how far one prior standard deviation of the mode moves
the face over the evaluated area, before and after the similarity alignment of the geometric
error (a mode the alignment removes, such as overall size, costs the metric nothing); and per
checkpoint, the correlation between the predicted and the true coefficient over the images and
the slope of the prediction on the truth (1: the mode is predicted in full, 0: the prediction
does not follow it), plus the RMS of the predicted and of the true coefficients; and how the
size of the face in the image is explained: the correlation of the predicted with the true depth
(the translation's Z) and of mode 0's prediction error (mode 0 is mostly overall size) with the
true depth (near 1: the encoder explains a nearer face by a larger one); and whether the
prediction's shrinkage (slopes below 1) costs the metric: the identity error (the predicted
identity under the true expression, as `mi-face eval` splits it) with the predicted identity
scaled by each of `--scales`, and with the true coefficients of the first K modes swapped in for
each K of `--swap` (how much of the identity error the modes beyond K carry). Writes
results/mofa_identity_<model>[_raster][_TAG].json and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def predictions(encoder, lay, corpus, n: int):
    """(predicted, true) identity coefficients (n, n_id), (predicted, true) depths (n,) and
    the true expressions (n, n_exp) of the first n corpus images."""
    from mi_face.nets.evaluate import predicted_batches

    P, T, zp, zt, D = [], [], [], [], []
    for b, X, _ in predicted_batches(encoder, corpus, n):
        pred = [lay.split(x) for x in X]
        true = [lay.split(c.astype(np.float64)) for c in b["codes"]]
        P += [c.alpha for c in pred]
        T += [c.alpha for c in true]
        zp += [c.translation[2] for c in pred]
        zt += [c.translation[2] for c in true]
        D += [c.delta for c in true]
    return np.array(P), np.array(T), np.array(zp), np.array(zt), np.array(D)


def identity_error(model, A, T, D) -> float:
    """Mean identity error (mm) of the identities A under the true expressions D against the
    true identities T."""
    from mi_face.metrics import geometric_error

    return float(np.mean([geometric_error(model, model.shape(a, d), model.shape(t, d))
                          for a, t, d in zip(A, T, D, strict=True)]))


def with_true_modes(P, T, k: int):
    """The predicted identities P with the true coefficients of the first k modes."""
    A = P.copy()
    A[:, :k] = T[:, :k]
    return A


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", type=Path, nargs="+",
                    default=[Path("benchmarks/results/mofa_ict_encoder_run_xz128k.pt")])
    ap.add_argument("--data", type=Path, default=Path("benchmarks/results/mofa/val"))
    ap.add_argument("--images", type=int, default=80)
    ap.add_argument("--modes", type=int, default=8)
    ap.add_argument("--scales", type=float, nargs="+", default=[1.0, 1.25, 1.5, 2.0],
                    help="factors on the predicted identity for the scaled identity errors")
    ap.add_argument("--swap", type=int, nargs="+", default=[8, 20, 40],
                    help="numbers of leading modes whose true coefficients are swapped in")
    ap.add_argument("--tag", default="", help="appended to the JSON's name (keeps other results)")
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()
    if min(args.swap) < 1:
        ap.error("--swap: the numbers of leading modes must be at least 1")

    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.metrics import geometric_error
    from mi_face.nets.train import load_encoder

    corpus = Corpus(args.data)
    n = min(args.images, len(corpus))
    runs = {}
    model = None
    for path in args.checkpoint:
        encoder, model, _, cfg = load_encoder(path)
        lay = model.layout()
        P, T, zp, zt, D = predictions(encoder, lay, corpus, n)
        runs[Path(cfg.out).name] = {
            "depth_correlation": float(np.corrcoef(zp, zt)[0, 1]),
            "mode0_error_depth_correlation": float(np.corrcoef(P[:, 0] - T[:, 0], zt)[0, 1]),
            "correlation": [float(np.corrcoef(P[:, k], T[:, k])[0, 1]) for k in range(P.shape[1])],
            "slope": [float(np.polyfit(T[:, k], P[:, k], 1)[0]) for k in range(P.shape[1])],
            "predicted_rms": float(np.sqrt(np.mean(P ** 2))),
            "true_rms": float(np.sqrt(np.mean(T ** 2))),
            "scaled_identity_mm": {str(s): identity_error(model, s * P, T, D)
                                   for s in args.scales},
            "true_modes_identity_mm": {str(k): identity_error(model, with_true_modes(P, T, k),
                                                              T, D) for k in args.swap}}
    n_id, n_exp = model.n_id, model.n_exp
    face = model.face_mask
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
    tag = f"_{args.tag}" if args.tag else ""
    atomic_write_text(args.output / f"mofa_identity_{corpus.manifest['model']}{raster}{tag}.json",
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
    for key, label in (("depth_correlation", "predicted vs true depth (correlation)"),
                       ("mode0_error_depth_correlation",
                        "mode 0's error vs true depth (correlation)")):
        print(f"| {label} | | | " + " | ".join(f"{runs[r][key]:.2f}" for r in names) + " |")
    print("| RMS predicted / true | | | " + " | ".join(
        f"{runs[r]['predicted_rms']:.2f} / {runs[r]['true_rms']:.2f}" for r in names) + " |")
    print(f"| identity error (mm), predicted identity x {' / '.join(map(str, args.scales))} | | | "
          + " | ".join(" / ".join(f"{v:.2f}" for v in runs[r]["scaled_identity_mm"].values())
                       for r in names) + " |")
    print(f"| identity error (mm), true modes 0-{' / '.join(str(k - 1) for k in args.swap)} "
          "swapped in | | | " + " | ".join(" / ".join(
              f"{v:.2f}" for v in runs[r]["true_modes_identity_mm"].values()) for r in names)
          + " |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
