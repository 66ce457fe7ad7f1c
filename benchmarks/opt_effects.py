"""Which effect makes Opt move the shape away from the truth? (issue 25's question, measured)

    python benchmarks/opt_effects.py [--model ict] [--cases 8] [--spp 256]

Path-traced cases with the HDR map behind the face (`make_case(background_kind=
"environment")`, the same random stream as `mi-face bench fit --background environment`).
Each variant runs Opt (2 pose + light steps, then 5 on all parts, exact landmarks) from two
starts: the *truth* (the true code: an unbiased energy keeps the shape where it is, so the
error Opt ends at is the energy's bias) and the *landmark stage* (what a user gets). Reported:
the geometric error over the face area and the inner face (95 mm), mm, mean over the cases,
and the share of cases where Opt left the shape worse than its start. The control row fits
images of mi_face's own image formation (the raster reference under the light's SH): no model
error, so what remains there is the prior's and the solver's share.
Writes results/opt_effects_<model>.json and prints the table.
"""

from __future__ import annotations

import dataclasses

import numpy as np

# Variant -> changes of Opt's settings (and the image the cases are fitted to).
VARIANTS = {
    "SH-Lambertian, backface culling (before)": {"visibility": "off", "robust": False},
    "+ camera visibility (ray cast)": {"visibility": "camera", "robust": False},
    "+ camera visibility + the face's shadows": {"visibility": "shadows", "robust": False},
    "+ one bounce of interreflection": {"visibility": "bounce", "robust": False},
    "shadows, robust weights (default)": {"visibility": "shadows", "robust": True},
    "bounce, robust weights": {"visibility": "bounce", "robust": True},
    "shadows, 10x landmark weight": {"visibility": "shadows", "robust": False,
                                     "weights": {"land": 10.0}},
    "shadows, 3x prior": {"visibility": "shadows", "robust": False,
                          "weights": {"reg": 3 * 0.01 / 255}},
    "shadows, 1/3 prior": {"visibility": "shadows", "robust": False,
                           "weights": {"reg": 0.01 / 255 / 3}},
    "control: image of mi_face's own model": {"image": "raster", "visibility": "off",
                                              "robust": False},
}


def main() -> int:
    from _opt_study import environment_cases, setup, study_parser, write_study

    ap = study_parser(__doc__.splitlines()[0], cases=8, spp=256)
    ap.add_argument("--variants", nargs="*", default=list(VARIANTS),
                    help="which rows to run (names as in the table)")
    args = ap.parse_args()

    from mi_face.fitting import FitSettings, Observation
    from mi_face.metrics import geometric_error

    model, camera, fitter, envmaps = setup(args.model)
    lay = model.layout()
    cases = environment_cases(model, camera, envmaps, args.cases, args.spp)

    def errors(V, case, inner):
        return (geometric_error(model, V, case.vertices),
                geometric_error(model, V, case.vertices, inner))

    rows = []
    for name in args.variants:
        change = dict(VARIANTS[name])
        image_kind = change.pop("image", "path")
        # Measured before Opt's skin-colour detail (docs/notes/fitting-log.md): its albedo
        # modes only.
        base = FitSettings(stages=("landmarks", "opt")).with_opt(albedo_detail=0)
        weights = dataclasses.replace(base.opt.weights, **change.pop("weights", {}))
        settings = base.with_opt(weights=weights, **change)
        from_truth = dataclasses.replace(settings, stages=("opt",))
        out = {"variant": name, "truth": [], "landmarks": [], "opt": [], "opt_from_truth": [],
               "opt_seconds": []}
        for case, raster, inner in cases:
            obs = [Observation(raster if image_kind == "raster" else case.image,
                               case.landmarks, case.confidence.copy())]
            r = fitter.fit(obs, settings, progress=lambda m: None)
            t = fitter.fit(obs, from_truth, init=lay.join(case.code)[None],
                           progress=lambda m: None)
            out["landmarks"].append(errors(r.snapshots["landmarks"][1][0], case, inner))
            out["opt"].append(errors(r.snapshots["opt"][1][0], case, inner))
            out["opt_from_truth"].append(errors(t.snapshots["opt"][1][0], case, inner))
            out["opt_seconds"].append(next(e["seconds"] for e in r.log if e["stage"] == "opt"))
        lm, op = np.array(out["landmarks"]), np.array(out["opt"])
        out["summary"] = {
            "landmarks_mm": lm.mean(0).tolist(), "opt_mm": op.mean(0).tolist(),
            "opt_from_truth_mm": np.array(out["opt_from_truth"]).mean(0).tolist(),
            "opt_worse_share": float((op[:, 0] > lm[:, 0]).mean()),
            "opt_seconds": float(np.median(out["opt_seconds"]))}
        rows.append(out)
        s = out["summary"]
        print(f"  {name}: from truth {s['opt_from_truth_mm'][0]:.2f} / "
              f"{s['opt_from_truth_mm'][1]:.2f} mm; landmarks {s['landmarks_mm'][0]:.2f} -> "
              f"opt {s['opt_mm'][0]:.2f} mm", flush=True)
    result = {"model": model.name, "cases": args.cases, "spp": args.spp,
              "lights": sorted({c.light for c, _, _ in cases}), "rows": rows}
    write_study(args.output / f"opt_effects_{args.model}.json", result, table)
    return 0


def table(result: dict) -> str:
    lines = [f"{result['model']}, {result['cases']} path-traced cases ({result['spp']} spp), "
             "the HDR map behind the face, exact landmarks; full face / inner face (mm)", "",
             "| Opt's image formation | Opt from the truth | landmark stage | Opt after it | "
             "Opt worse than its start | Opt time |", "|---|---|---|---|---|---|"]
    for r in result["rows"]:
        s = r["summary"]
        f = lambda v: f"{v[0]:.2f} / {v[1]:.2f}"  # noqa: E731
        lines.append(f"| {r['variant']} | {f(s['opt_from_truth_mm'])} | {f(s['landmarks_mm'])} "
                     f"| {f(s['opt_mm'])} | {100 * s['opt_worse_share']:.0f} % | "
                     f"{1e3 * s['opt_seconds']:.0f} ms |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
