"""Which kind of albedo detail outside the model's space moves Opt's shape? (issue 25)

    python benchmarks/albedo_detail_effects.py [--model ict] [--cases 6] [--spp 128]

The same faces (shape, pose, light, the HDR map behind them) rendered with each kind of
`data.skin_detail.DETAIL_KINDS` alone, with none and with all of them; each is fitted with the
default pipeline's landmark stage and Opt (exact landmarks), and Opt also from the true code
(where an unbiased energy would stay). Reported: the geometric error over the face area and
the inner face (95 mm), mm, mean over the cases, and the share of cases where Opt left the
shape worse than the landmark stage. Writes results/albedo_detail_effects_<model>.json.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np


def main() -> int:
    from mi_face.data.skin_detail import DETAIL_KINDS

    variants = {"none (the model's albedo)": None, **{k: (k,) for k in DETAIL_KINDS},
                "all": DETAIL_KINDS}
    from _opt_study import setup, study_parser

    ap = study_parser(__doc__.splitlines()[0], cases=6, spp=128)
    ap.add_argument("--visibility", default=None, help="Opt's visibility (default: today's)")
    ap.add_argument("--robust", choices=["on", "off"], default=None)
    ap.add_argument("--albedo-detail", type=int, default=None,
                    help="Opt's albedo detail harmonics (default: today's)")
    ap.add_argument("--tag", default="", help="suffix of the JSON's name")
    ap.add_argument("--variants", nargs="*", default=list(variants))
    args = ap.parse_args()

    from mi_face.data.synthetic import make_case
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting import FitSettings, Observation
    from mi_face.metrics import geometric_error, inner_face_mask

    model, camera, fitter, envmaps = setup(args.model)
    lay = model.layout()
    change = {}
    if args.visibility:
        change["visibility"] = args.visibility
    if args.robust:
        change["robust"] = args.robust == "on"
    if args.albedo_detail is not None:
        change["albedo_detail"] = args.albedo_detail
    settings = FitSettings(stages=("landmarks", "opt")).with_opt(**change)
    from_truth = dataclasses.replace(settings, stages=("opt",))

    rows = []
    for name in args.variants:
        kinds = variants[name]
        out = {"variant": name, "landmarks": [], "opt": [], "opt_from_truth": []}
        for i in range(args.cases):
            case = make_case(model, camera, np.random.default_rng([7, i]), envmaps,
                             spp=args.spp, background_kind="environment",
                             appearance="model" if kinds is None else "detailed",
                             detail_kinds=kinds)
            inner = inner_face_mask(model, case.vertices)

            def errors(V, case=case, inner=inner):
                return (geometric_error(model, V, case.vertices),
                        geometric_error(model, V, case.vertices, inner))

            obs = [Observation(case.image, case.landmarks, case.confidence.copy())]
            r = fitter.fit(obs, settings, progress=lambda m: None)
            t = fitter.fit(obs, from_truth, init=lay.join(case.code)[None],
                           progress=lambda m: None)
            out["landmarks"].append(errors(r.snapshots["landmarks"][1][0]))
            out["opt"].append(errors(r.snapshots["opt"][1][0]))
            out["opt_from_truth"].append(errors(t.snapshots["opt"][1][0]))
        lm, op = np.array(out["landmarks"]), np.array(out["opt"])
        out["summary"] = {
            "landmarks_mm": lm.mean(0).tolist(), "opt_mm": op.mean(0).tolist(),
            "opt_from_truth_mm": np.array(out["opt_from_truth"]).mean(0).tolist(),
            "opt_worse_share": float((op[:, 0] > lm[:, 0]).mean())}
        rows.append(out)
        s = out["summary"]
        print(f"  {name}: from truth {s['opt_from_truth_mm'][0]:.2f} / "
              f"{s['opt_from_truth_mm'][1]:.2f} mm; landmarks {s['landmarks_mm'][0]:.2f} / "
              f"{s['landmarks_mm'][1]:.2f} -> opt {s['opt_mm'][0]:.2f} / {s['opt_mm'][1]:.2f}",
              flush=True)
    result = {"model": model.name, "cases": args.cases, "spp": args.spp,
              "settings": {"visibility": settings.opt.visibility,
                           "robust": settings.opt.robust,
                           "albedo_detail": settings.opt.albedo_detail},
              "rows": rows}
    path = args.output / f"albedo_detail_effects_{args.model}{args.tag}.json"
    result = merged(json.loads(path.read_text()) if path.is_file() else None, result,
                    list(variants))
    atomic_write_text(path, json.dumps(result, indent=1))
    print()
    print(table(result))
    return 0


def merged(old: dict | None, new: dict, order: list) -> dict:
    """`new` with the rows of `old` it did not re-run, when both measured the same thing
    (model, cases, spp, settings): each variant's cases are drawn on their own, so a file
    grown variant by variant equals one run of them all."""
    same = old is not None and all(old.get(k) == new[k]
                                   for k in ("model", "cases", "spp", "settings"))
    if not same:
        return new
    rows = {r["variant"]: r for r in old["rows"]} | {r["variant"]: r for r in new["rows"]}
    return {**new, "rows": [rows[v] for v in order if v in rows]}


def table(*results: dict) -> str:
    """One row per albedo detail kind; per result (one per count of Opt's detail harmonics)
    Opt's error from the truth and after the landmark stage."""
    first = results[0]
    ks = [r["settings"]["albedo_detail"] for r in results]
    lines = [f"{first['model']}, {first['cases']} path-traced cases ({first['spp']} spp), the "
             "HDR map behind the face, exact landmarks; full face / inner face (mm); K: Opt's "
             "skin-colour detail harmonics", "",
             "| albedo detail in the image | landmark stage | " + " | ".join(
                 f"Opt from the truth, K = {k}" for k in ks) + " | " + " | ".join(
                 f"Opt after the landmarks, K = {k}" for k in ks) + " |",
             "|---|---|" + "---|" * (2 * len(ks))]
    f = lambda v: f"{v[0]:.2f} / {v[1]:.2f}"  # noqa: E731
    for name in dict.fromkeys(r["variant"] for res in results for r in res["rows"]):
        got = [next((r["summary"] for r in res["rows"] if r["variant"] == name), None)
               for res in results]
        lm = next(g for g in got if g is not None)["landmarks_mm"]
        cells = [f(g["opt_from_truth_mm"]) if g else "-" for g in got] + \
            [f"{f(g['opt_mm'])} ({100 * g['opt_worse_share']:.0f} % worse)" if g else "-"
             for g in got]
        lines.append(f"| {name} | {f(lm)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
