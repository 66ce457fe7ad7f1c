"""Opt's settings against its geometric error on path-traced cases (an ablation).

    python benchmarks/opt_settings.py [--model ict] [--cases 6] [--spp 64]

Each setting fits the same path-traced cases (HDR light, `mi_face.data.synthetic`) from their
exact landmarks through the landmark stage and Opt, and reports the geometric error after each
(mm, after similarity alignment, mean over the cases) and Opt's median time. Settings: the
defaults (w_land 1, 5 full steps, 2000 sampled vertices), a 10x / 30x / 100x landmark weight,
10 full steps, 500, 1000, 4000 and all vertices. Writes results/opt_settings_<model>.json
and prints a table.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

SETTINGS = {"defaults": {}, "w_land 10": {"land": 10.0}, "w_land 30": {"land": 30.0},
            "w_land 100": {"land": 100.0}, "10 full steps": {"iterations": 10},
            "500 vertices": {"samples": 500}, "1000 vertices": {"samples": 1000},
            "4000 vertices": {"samples": 4000}, "all vertices": {"samples": None}}


def main() -> int:
    from _opt_study import setup, study_parser

    ap = study_parser(__doc__.splitlines()[0], cases=6, spp=64)
    args = ap.parse_args()

    from mi_face.data.synthetic import make_case
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting import FitSettings, Observation
    from mi_face.metrics import geometric_error

    model, camera, fitter, envmaps = setup(args.model)
    rng = np.random.default_rng(0)
    cases = [make_case(model, camera, rng, envmaps, spp=args.spp) for _ in range(args.cases)]
    mean = model.mean_shape.astype(np.float64)
    rows = []
    for name, change in SETTINGS.items():
        # Measured before Opt's skin-colour detail (docs/notes/fitting-log.md): its albedo
        # modes only.
        base = FitSettings(stages=("landmarks", "opt")).with_opt(albedo_detail=0)
        w = dataclasses.replace(base.opt.weights,
                                land=change.get("land", base.opt.weights.land))
        settings = base.with_opt(weights=w, **{k: v for k, v in change.items() if k != "land"})
        geo = {"mean face": [], "landmarks": [], "opt": []}
        seconds = []
        for case in cases:
            r = fitter.fit([Observation(case.image, case.landmarks,
                                                case.confidence.copy())], settings,
                    progress=lambda m: None)
            geo["mean face"].append(geometric_error(model, mean, case.vertices))
            for stage in ("landmarks", "opt"):
                geo[stage].append(geometric_error(model, r.snapshots[stage][1][0],
                                                  case.vertices))
            seconds.append(next(e["seconds"] for e in r.log if e["stage"] == "opt"))
        rows.append({"setting": name, **{k: float(np.mean(v)) for k, v in geo.items()},
                     "opt_seconds": float(np.median(seconds))})
        print(f"  {name}: landmarks {rows[-1]['landmarks']:.3f} -> opt {rows[-1]['opt']:.3f} mm",
              flush=True)
    lights = sorted({c.light for c in cases})
    atomic_write_text(args.output / f"opt_settings_{args.model}.json",
                      json.dumps({"model": model.name, "cases": args.cases, "spp": args.spp,
                                  "lights": lights, "rows": rows}, indent=1))
    print(f"\n{model.name}, {args.cases} path-traced cases ({args.spp} spp), exact landmarks\n")
    print("| Opt setting | mean face (mm) | landmarks (mm) | opt (mm) | Opt time |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['setting']} | {r['mean face']:.2f} | {r['landmarks']:.2f} | {r['opt']:.2f} "
              f"| {1e3 * r['opt_seconds']:.0f} ms |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
