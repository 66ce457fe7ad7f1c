"""The focal length as a free parameter of the landmark stage: how well 68 landmarks tell it.

    python benchmarks/focal.py [--model builtin ict] [--cases 6] [--fov 12 25 40 60]

Faces of `mi-face bench fit`'s distribution (identity 0.8 sigma, expressions 0.5, yaw -45..45,
pitch and roll -15..15 degrees) photographed by cameras of several vertical fields of view at
240x240 px, each face at the distance that gives it the size it has at 25 degrees and 600
mm, so that a wide angle means a close camera and strong perspective. The landmarks are the
projected model landmarks, exact and with 2 px of Gaussian noise. Each set is fitted by the
landmark stage with the default camera (25 degrees) and with the focal length fitted from
that start (`fitting.landmark_init.fit_focal`, `mi-face fit --fit-focal`). Reported per true
field of view: the fitted field of view (median and the 10-90 % range over the cases) and the
geometric error of the landmark stage's shape (face area, after similarity alignment) with
the default and with the fitted camera. Writes results/focal.json and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

DEFAULT_FOV = 25.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", default=["builtin", "ict"])
    ap.add_argument("--cases", type=int, default=6)
    ap.add_argument("--fov", type=float, nargs="+", default=[12.0, 25.0, 40.0, 60.0])
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/focal.json"))
    args = ap.parse_args()

    from mi_face.camera import Camera
    from mi_face.data.synthetic import make_case
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting.landmark_init import fit_focal, fit_landmarks_robust
    from mi_face.metrics import geometric_error
    from mi_face.model.importers import load_model

    default = Camera.from_fov(240, 240, DEFAULT_FOV)
    rows = []
    for spec in args.model:
        model = load_model(spec)
        rng = np.random.default_rng(0)
        for fov in args.fov:
            true_cam = Camera.from_fov(240, 240, fov)
            runs = {"exact": [], "noisy": []}
            for _ in range(args.cases):
                case = make_case(model, default, rng, kind="raster")
                c = case.code
                t = c.translation * [1, 1, true_cam.fy / default.fy]  # the same size in the image
                defined = model.landmarks >= 0
                pts = np.zeros((68, 2))
                pts[defined] = true_cam.project_posed(case.vertices[model.landmarks[defined]],
                                                      c.rotation, t)
                for kind, p in (("exact", pts), ("noisy", pts + rng.normal(0, 2.0, pts.shape))):
                    error = {}
                    for how in ("default", "fitted"):
                        cam, fov_fit = default, DEFAULT_FOV
                        if how == "fitted":
                            cam, info = fit_focal(model, default, [(p, case.confidence, None)])
                            fov_fit = info["fov_y_deg"]
                        f = fit_landmarks_robust(model, cam, p, case.confidence.copy())
                        error[how] = geometric_error(
                            model, model.shape(f.code.alpha, f.code.delta), case.vertices)
                    runs[kind].append((fov_fit, error["default"], error["fitted"]))
            for kind, r in runs.items():
                a = np.array(r)
                rows.append({"model": model.name, "true_fov_deg": fov, "landmarks": kind,
                             "cases": len(a), "fitted_fov_deg": a[:, 0].tolist(),
                             "error_default_mm": a[:, 1].tolist(),
                             "error_fitted_mm": a[:, 2].tolist()})
                print(f"  {model.name}, {fov:g} degrees, {kind}: fitted "
                      f"{np.median(a[:, 0]):.1f} degrees, error {a[:, 1].mean():.2f} -> "
                      f"{a[:, 2].mean():.2f} mm", flush=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.output, json.dumps({"default_fov_deg": DEFAULT_FOV, "rows": rows},
                                              indent=1))
    print()
    print(table(rows))
    return 0


def table(rows: list) -> str:
    lines = ["| model | true field of view | landmarks | fitted (median, 10-90 %) | "
             "shape error, default camera | shape error, fitted camera | better |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        fov = np.array(r["fitted_fov_deg"])
        d, f = np.array(r["error_default_mm"]), np.array(r["error_fitted_mm"])
        lines.append(f"| {r['model']} | {r['true_fov_deg']:g} deg | {r['landmarks']} | "
                     f"{np.median(fov):.1f} deg ({np.percentile(fov, 10):.1f}-"
                     f"{np.percentile(fov, 90):.1f}) | {d.mean():.2f} mm | {f.mean():.2f} mm | "
                     f"{int((f < d).sum())} of {len(d)} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
