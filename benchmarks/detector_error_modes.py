"""Does a correlated noise model of a dense detector's error help the landmark stage?

    python benchmarks/detector_error_modes.py [--model ict builtin] [--views 48]

A dense detector's errors are a smooth field over the face, not independent per point
(docs/fitting.md, "Dense landmarks"). This measures the obvious model of that: the error
fields of the first half of `--views` path-traced faces of the model (as `mi-face model
correspondence` draws them, the detector's points against where the shipped correspondence's
vertices of the true shape project, per point in units of its measured noise and the box
size) give K principal modes; the landmark stage then fits K amplitudes of them with a unit
prior next to the shape (`DensePoints.modes`), i.e. a Gaussian noise with covariance
sigma^2 I + M M^T. Scored on the other half of the views (held out from the modes): the
variance share the modes explain there, and the landmark stage's geometric error for each K
and each scale of the independent part's noise (K = 0 is today's model, whose calibrated
scale is 3). Writes benchmarks/results/detector_error_modes_<model>.json and prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

MODES = (0, 4, 8, 12, 16)
SCALES = (1.5, 2.0, 3.0, 4.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", default=["ict", "builtin"])
    ap.add_argument("--views", type=int, default=48)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()

    from mi_face.detect import detector
    from mi_face.fileio import atomic_write_text

    det = detector("mediapipe")
    for name in args.model:
        result = measure(name, det, args.views)
        out = args.output / f"detector_error_modes_{name}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(result, indent=1))
        print("\n" + table(result) + f"\n\nwrote {out}")
    return 0


def measure(name: str, det, n_views: int) -> dict:
    """The modes from the first half of `n_views` views, scored on the second."""
    from mi_face.detect.correspondence import load_correspondence
    from mi_face.detect.measure import build_correspondence
    from mi_face.errors import MiFaceError
    from mi_face.fitting.benchmark import DETECTED_NOISE_PX
    from mi_face.fitting.landmark_init import fit_landmarks_robust
    from mi_face.fitting.problem import DensePoints
    from mi_face.metrics import geometric_error
    from mi_face.model.importers import load_model
    from mi_face.resources import envmap_files

    model = load_model(name)
    corr = load_correspondence(model, det.name)
    print(f"{name}: rendering {n_views} views ...", flush=True)
    _, views = build_correspondence(model, det, views=n_views, envmaps=envmap_files(),
                                    progress=lambda m: None)
    on = corr.used
    median = float(np.median(corr.noise_share[on]))
    unit = np.maximum(np.nan_to_num(corr.noise_share, nan=np.inf), median)[on]
    base = dataclasses.replace(corr, noise_scale=1.0)

    def field(v):
        truth = v.camera.project_posed(v.vertices[corr.vertices[on]], v.code.rotation,
                                       v.code.translation)
        return ((v.points[on] - truth) / v.size / unit[:, None]).ravel()

    half = len(views) // 2
    train, test = views[:half], views[half:]
    E = np.stack([field(v) for v in train])
    _, S, Vt = np.linalg.svd(E, full_matrices=False)
    lam = S ** 2 / len(train)
    Et = np.stack([field(v) for v in test])
    explained = {k: (float(lam[:k].sum() / np.mean(np.sum(E ** 2, 1))),
                     float(np.mean(np.sum((Et @ Vt[:k].T) ** 2, 1)) /
                           np.mean(np.sum(Et ** 2, 1))))
                 for k in MODES if k <= len(train)}
    mean = model.mean_shape.astype(np.float64)

    def stage_error(v, k, scale) -> float:
        modes = None
        if k:
            modes = (np.sqrt(lam[:k])[:, None] * Vt[:k]).reshape(k, -1, 2) * \
                unit[None, :, None] * v.size
        dense = DensePoints(v.points[on], corr.vertices[on], base.weights()[on],
                            scale * base.sigma_share * v.size, modes)
        try:
            f = fit_landmarks_robust(model, v.camera, np.zeros((68, 2)), np.zeros(68),
                                     DETECTED_NOISE_PX, dense=dense)
        except MiFaceError:  # refused: the mean face, as calibrate_noise counts it
            return geometric_error(model, mean, v.vertices)
        return geometric_error(model, model.shape(f.code.alpha, f.code.delta), v.vertices)

    rows = []
    for k in explained:  # at most as many modes as views
        for scale in SCALES:
            e = float(np.mean([stage_error(v, k, scale) for v in test]))
            rows.append({"modes": k, "scale": scale, "geometric_mm": e,
                         "explained_train": explained[k][0],
                         "explained_held_out": explained[k][1]})
            print(f"  K {k:2d}, noise x{scale:g}: {e:.3f} mm", flush=True)
    return {"model": name, "detector": det.name, "views": len(views),
            "train_views": len(train), "held_out_views": len(test),
            "mean_face_mm": float(np.mean([geometric_error(model, mean, v.vertices)
                                           for v in test])), "rows": rows}


def table(result: dict) -> str:
    scales = sorted({r["scale"] for r in result["rows"]})
    lines = [f"{result['model']}: {result['train_views']} views for the modes, "
             f"{result['held_out_views']} held out (mean face {result['mean_face_mm']:.2f} mm)",
             "", "| error modes K | variance explained (modes' views / held out) | " +
             " | ".join(f"landmark stage, noise x{s:g}" for s in scales) + " |",
             "|" + "---|" * (2 + len(scales))]
    for k in sorted({r["modes"] for r in result["rows"]}):
        rs = {r["scale"]: r for r in result["rows"] if r["modes"] == k}
        r0 = rs[scales[0]]
        lines.append(f"| {k} | {100 * r0['explained_train']:.0f} % / "
                     f"{100 * r0['explained_held_out']:.0f} % | " + " | ".join(
                         f"{rs[s]['geometric_mm']:.2f} mm "
                         f"({100 * (1 - rs[s]['geometric_mm'] / result['mean_face_mm']):.0f} %)"
                         for s in scales) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, "detector_error_modes.py"))
