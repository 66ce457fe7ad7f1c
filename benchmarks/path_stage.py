"""The path-traced stage's settings against its geometric error (an ablation).

    python benchmarks/path_stage.py [--model ict] [--cases 6] [--spp 128]

The same path-traced cases as `mi-face bench fit --background environment` draws them (seed 0,
the HDR map behind the face), fitted from their exact landmarks through the landmark stage and
Opt once; then the path stage (`mi_face.fitting.path_stage`) runs from Opt's result with each
setting: the defaults (direct_projective, 4 spp, 40 iterations, no boundary passes), the
projective integrator's boundary passes on (1 sample per pixel: the gradients of visibility
discontinuities), and prb_projective (interreflection). Reports the full-face and inner-face
error after each stage (mm, after similarity alignment, mean over the cases), the share of
cases the stage left worse than Opt, and its median time. Writes
results/path_stage_<model>.json and prints a table.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

SETTINGS = {"defaults": {}, "boundary passes, 1 spp": {"boundary_spp": 1},
            "prb_projective (interreflection)": {"integrator": "prb_projective"}}


def main() -> int:
    from _opt_study import setup, study_parser

    ap = study_parser(__doc__.splitlines()[0], cases=6, spp=128)
    args = ap.parse_args()

    from mi_face.data.synthetic import make_case
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting import FitSettings, Observation, PathSettings, fit_path
    from mi_face.metrics import geometric_error, inner_face_mask

    model, camera, fitter, envmaps = setup(args.model)
    rng = np.random.default_rng(0)
    lay = model.layout()
    mean = model.mean_shape.astype(np.float64)
    errors = {k: [] for k in ("mean face", "landmarks", "opt", *SETTINGS)}
    seconds = {k: [] for k in SETTINGS}
    lights = set()
    for i in range(args.cases):
        case = make_case(model, camera, rng, envmaps, spp=args.spp,
                         background_kind="environment")
        inner = inner_face_mask(model, case.vertices)
        lights.add(case.light)

        def error(V, truth=case.vertices, inner=inner):
            return (geometric_error(model, V, truth), geometric_error(model, V, truth, inner))

        r = fitter.fit([Observation(case.image, case.landmarks, case.confidence.copy())],
                       FitSettings(), progress=lambda m: None)
        errors["mean face"].append(error(mean))
        for stage in ("landmarks", "opt"):
            errors[stage].append(error(r.snapshots[stage][1][0]))
        X, _, albedo = r.snapshots["opt"]
        obs = Observation(case.image, case.landmarks, case.confidence.copy(),
                          landmark_vertices=r.landmark_vertices[0])
        for name, change in SETTINGS.items():
            p = fit_path(model, camera, X, [obs], albedo,
                         dataclasses.replace(PathSettings(), **change))
            c = lay.split(p.x[0])
            errors[name].append(error(model.shape(c.alpha, c.delta)))
            seconds[name].append(p.seconds)
        print(f"  case {i}: landmarks {errors['landmarks'][-1][0]:.2f}, opt "
              f"{errors['opt'][-1][0]:.2f}, " + ", ".join(
                  f"{k} {errors[k][-1][0]:.2f}" for k in SETTINGS) + " mm", flush=True)
    opt = np.array(errors["opt"])[:, 0]
    rows = [{"setting": k, "full_mm": float(np.mean(np.array(v)[:, 0])),
             "inner_mm": float(np.mean(np.array(v)[:, 1])),
             **({"worse_than_opt": float(np.mean(np.array(v)[:, 0] > opt)),
                 "seconds": float(np.median(seconds[k]))} if k in SETTINGS else {})}
            for k, v in errors.items()]
    atomic_write_text(args.output / f"path_stage_{args.model}.json",
                      json.dumps({"model": model.name, "cases": args.cases, "spp": args.spp,
                                  "lights": sorted(lights), "rows": rows}, indent=1))
    print(f"\n{model.name}, {args.cases} path-traced cases ({args.spp} spp), the HDR map "
          "behind the face, exact landmarks\n")
    print(table(rows))
    return 0


def table(rows: list) -> str:
    """The markdown table of the rows (also docs/tables.py's)."""
    out = ["| stage / path-stage setting | full face (mm) | inner face (mm) | worse than Opt | "
           "path stage time |", "|---|---|---|---|---|"]
    for r in rows:
        worse = f"{100 * r['worse_than_opt']:.0f} %" if "worse_than_opt" in r else "-"
        time = f"{r['seconds']:.1f} s" if "seconds" in r else "-"
        out.append(f"| {r['setting']} | {r['full_mm']:.2f} | {r['inner_mm']:.2f} | {worse} | "
                   f"{time} |")
    return "\n".join(out)


if __name__ == "__main__":
    raise SystemExit(main())
