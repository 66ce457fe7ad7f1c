"""How far Opt gets in its steps: from the landmark stage and from the truth, step by step.

    python benchmarks/opt_convergence.py [--model ict] [--cases 6] [--spp 64] [--steps 5 15 40]

Path-traced cases with the HDR map behind the face (`make_case(background_kind=
"environment")`, the random stream of `opt_effects.py`), fitted from their exact landmarks two
ways: the benchmark's image with today's default Opt, and the control of `opt_effects.py`,
the same face rendered by mi_face's own image formation (the raster reference under the
light's SH, Opt without visibility), where the energy has no model error. Opt runs 2 pose
steps and then `--steps` full steps from the landmark stage, and from the true code. If the
energy's minimum near the truth is what Opt reaches, the two starts end at the same error;
where the landmark start ends further away at a higher energy, Opt has not converged (or
stopped in another minimum). Reported per image kind, start and step count: the geometric
error over the face area and the inner face (mm, mean over the cases), Opt's last energy (its
own sampled evaluation, mean) and the share of cases Opt left worse than its start.
Writes results/opt_convergence_<model>.json and prints the table.
"""

from __future__ import annotations

import dataclasses

import numpy as np


def main() -> int:
    from _opt_study import environment_cases, setup, study_parser, write_study

    ap = study_parser(__doc__.splitlines()[0], cases=6, spp=64)
    ap.add_argument("--steps", type=int, nargs="+", default=[5, 15, 40])
    args = ap.parse_args()

    from mi_face.fitting import FitSettings, Observation
    from mi_face.metrics import geometric_error

    model, camera, fitter, envmaps = setup(args.model)
    lay = model.layout()
    cases = [(c, {"path": c.image, "raster": raster}, inner)
             for c, raster, inner in environment_cases(model, camera, envmaps, args.cases,
                                                       args.spp)]

    # The image Opt sees -> what it knows of visibility (the raster has no shadows to know).
    kinds = {"path": FitSettings(), "raster": FitSettings().with_opt(visibility="off")}
    rows = []
    for kind, base in kinds.items():
        for start in ("landmarks", "truth"):
            for steps in args.steps:
                settings = dataclasses.replace(
                    base, opt_iterations=steps,
                    stages=("landmarks", "opt") if start == "landmarks" else ("opt",))
                full, inner, energy, worse = [], [], [], []
                for case, images, mask in cases:
                    obs = [Observation(images[kind], case.landmarks, case.confidence.copy())]
                    init = None if start == "landmarks" else lay.join(case.code)[None]
                    r = fitter.fit(obs, settings, init=init, progress=lambda m: None)
                    V = r.snapshots["opt"][1][0]
                    V0 = r.snapshots["landmarks"][1][0] if start == "landmarks" \
                        else case.vertices
                    full.append(geometric_error(model, V, case.vertices))
                    inner.append(geometric_error(model, V, case.vertices, mask))
                    worse.append(full[-1] > geometric_error(model, V0, case.vertices))
                    energy.append(float(np.ravel(next(
                        e for e in r.log if e["stage"] == "opt")["energies"][-1])[0]))
                rows.append({"image": kind, "start": start, "steps": steps,
                             "full_mm": float(np.mean(full)), "inner_mm": float(np.mean(inner)),
                             "energy": float(np.mean(energy)),
                             "worse_share": float(np.mean(worse))})
                print(f"  {kind}, from {start}, {steps} steps: {rows[-1]['full_mm']:.2f} / "
                      f"{rows[-1]['inner_mm']:.2f} mm, energy {rows[-1]['energy']:.4f}",
                      flush=True)
    result = {"model": model.name, "cases": args.cases, "spp": args.spp,
              "lights": sorted({c.light for c, _, _ in cases}), "rows": rows}
    write_study(args.output / f"opt_convergence_{args.model}.json", result, table)
    return 0


def table(result: dict) -> str:
    lines = [f"{result['model']}, {result['cases']} path-traced cases ({result['spp']} spp), "
             "the HDR map behind the face, exact landmarks", "",
             "| image Opt fits | Opt's start | full steps | full / inner face (mm) | "
             "Opt's last energy | worse than its start |", "|---|---|---|---|---|---|"]
    names = {"path": "path traced (default Opt)",
             "raster": "mi_face's own image formation (Opt without visibility)"}
    for r in result["rows"]:
        lines.append(f"| {names[r['image']]} | {r['start']} | {r['steps']} | "
                     f"{r['full_mm']:.2f} / {r['inner_mm']:.2f} | {r['energy']:.4f} | "
                     f"{100 * r['worse_share']:.0f} % |")
    return "\n".join(lines)


if __name__ == "__main__":
    from pathlib import Path

    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
