"""A mesh-AE decoder as the shape model of fitting, against the linear model, on the synthetic
fitting cases (path traced, `mi_face.data.synthetic`).

    python benchmarks/mesh_ae_fitting.py [--cases 8] [--iterations 200] [--epochs 30]
                                         [--latent 64] [-o DIR]

1. A mesh dataset from the built-in model's prior (200 identities at 0.8 sigma x 6
   expressions drawn from the prior at 0.5: the distribution the cases come from), and a CoMA
   autoencoder trained on it (resumable).
2. Per case (exact landmarks): the landmark stage of the linear model gives the pose; then
   - linear Opt (Gauss-Newton, 5 iterations) and linear Adam (same iterations as below),
   - the AE fit: Adam on the latent (prior units) + albedo, pose, light through the Dr.Jit
     point integrator (`mi_face.nets.mesh.fit`), from the latent mean and from the encoder's
     code of the linear landmark fit.
   Geometric error (mm, face region after similarity alignment), photometric error, landmark
   error (px) and seconds, next to the mean face and the AE's mean code.
Writes mesh_ae_fitting_<model>.json and prints the table.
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
    ap.add_argument("--cases", type=int, default=8)
    ap.add_argument("--iterations", type=int, default=200)
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--latent", type=int, default=64)
    ap.add_argument("--size", type=int, default=240)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/mesh_ae/fit"))
    ap.add_argument("--results", type=Path, default=Path("benchmarks/results"))
    ap.add_argument("--current-opt", action="store_true",
                    help="Opt at today's defaults instead of the measured one")
    args = ap.parse_args()
    opt_settings = {} if args.current_opt else MEASURED_OPT

    import torch

    from mi_face.camera import Camera
    from mi_face.data.synthetic import make_case
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting import FitSettings, Fitter, Observation
    from mi_face.metrics import geometric_error, landmark_error, photometric_error
    from mi_face.model.builtin import builtin_model
    from mi_face.nets.mesh.data import generate
    from mi_face.nets.mesh.fit import AEShapeModel, fit_ae
    from mi_face.nets.mesh.train import MeshAEConfig, train
    from mi_face.resources import shared_data_dir
    def fit_settings(stages, **opt):  # every Opt row alike
        return FitSettings(stages=stages).with_opt(**opt_settings, **opt)

    model = builtin_model()
    out = args.output
    data = out / "builtin_prior.npz"
    if not data.is_file():
        generate(model, 200, 6, 0.8, prior_expressions=0.5, seed=0).save(data)
    folder = out / "coma_prior"
    if not (folder / "metrics.json").is_file():
        train(MeshAEConfig(data=str(data), out=str(folder), model="coma", latent=args.latent,
                           epochs=args.epochs), resume=True)
    ae_metrics = json.loads((folder / "metrics.json").read_text())
    shape = AEShapeModel(folder / "checkpoint.pt", model)
    face = model.face_vertices

    def full(V_face):
        V = model.mean_shape.astype(np.float64).copy()
        V[face] = V_face
        return V

    root = shared_data_dir()
    envmaps = sorted((root / "envmaps").glob("*.hdr")) if root else []
    camera = Camera.from_fov(args.size, args.size, 25)
    fitter = Fitter(model, camera)
    rng = np.random.default_rng(7)
    rows = []
    for i in range(args.cases):
        case = make_case(model, camera, rng, envmaps, spp=args.spp)
        obs = Observation(case.image, case.landmarks, case.confidence.copy())

        def score(x, V, seconds, case=case):
            return {"geometric_mm": geometric_error(model, V, case.vertices),
                    "photometric": photometric_error(model, camera, x, V, case.image, case.mask),
                    "landmark_px": landmark_error(model, camera, x, V, case.landmarks,
                                                  case.confidence),
                    "seconds": seconds}

        row = {"case": i, "light": case.light}
        gn = fitter.fit([obs], fit_settings(stages=("landmarks", "opt")),
                 progress=lambda m: None)
        x_lm, V_lm = gn.snapshots["landmarks"][0][0], gn.snapshots["landmarks"][1][0]
        sec = {e["stage"]: e["seconds"] for e in gn.log}
        row["mean face"] = {"geometric_mm": geometric_error(model, model.mean_shape.astype(
            np.float64), case.vertices)}
        row["linear: landmarks"] = score(x_lm, V_lm, sec["landmarks"])
        row["linear: Opt (GN)"] = score(gn.snapshots["opt"][0][0], gn.snapshots["opt"][1][0],
                                        sec["opt"])
        ad = fitter.fit([obs], fit_settings(stages=("landmarks", "opt"),
                                                    optimizer="adam",
                                                    adam_iterations=args.iterations),
                 progress=lambda m: None)
        row["linear: Adam"] = score(ad.snapshots["opt"][0][0], ad.snapshots["opt"][1][0],
                                    {e["stage"]: e["seconds"] for e in ad.log}["opt"])
        with torch.no_grad():
            V_mean = full(shape.vertices(torch.zeros(shape.latent)).numpy())
        row["AE mean code"] = {"geometric_mm": geometric_error(model, V_mean, case.vertices)}
        t0 = time.perf_counter()
        r = fit_ae(shape, camera, obs, x_lm, args.iterations)
        row["AE: Adam"] = score(r.x, full(r.vertices), time.perf_counter() - t0)
        # the same, started from the encoder's code of the linear landmark fit
        t0 = time.perf_counter()
        r = fit_ae(shape, camera, obs, x_lm, args.iterations, u0=shape.latent_of(V_lm[face]))
        row["AE: Adam from encode(landmarks)"] = score(r.x, full(r.vertices),
                                                       time.perf_counter() - t0)
        rows.append(row)
        print(f"case {i + 1}/{args.cases} ({case.light}): " + ", ".join(
            f"{k} {v['geometric_mm']:.2f}" for k, v in row.items() if isinstance(v, dict)))
    methods = [k for k in rows[0] if isinstance(rows[0][k], dict)]
    summary = {m: {k: float(np.mean([r[m][k] for r in rows])) for k in rows[0][m]}
               for m in methods}
    result = {"model": model.name, "cases": args.cases, "size": args.size, "spp": args.spp,
              "iterations": args.iterations, "autoencoder": ae_metrics, "summary": summary,
              "rows": rows}
    atomic_write_text(args.results / "mesh_ae_fitting_builtin.json",
                      json.dumps(result, indent=1))
    print(table(result))
    return 0


def table(r: dict) -> str:
    ae = r["autoencoder"]
    lines = [f"CoMA latent {ae['latent']}: held-out reconstruction {ae['mean_mm']:.3f} mm; "
             f"{r['cases']} path-traced cases at {r['size']} px, exact landmarks", "",
             "| shape model / stage | geometric (mm) | photometric | landmarks (px) | s |",
             "|---|---|---|---|---|"]
    for m, s in r["summary"].items():
        cells = [f"{s['geometric_mm']:.2f}"] + [
            f"{s[k]:.3f}" if k in s else "" for k in ("photometric",)] + [
            f"{s[k]:.2f}" if k in s else "" for k in ("landmark_px", "seconds")]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
