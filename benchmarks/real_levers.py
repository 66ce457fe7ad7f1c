"""Opt's levers on real faces: which setting keeps the photometric fit from doing harm.

    python benchmarks/real_levers.py [--model ict] [--variants all it2 ...] [--quick]

Each variant runs `mi-face bench real --studies aflw2000,identity` (`mi_face.bench.real.run`)
with one change to Opt, the landmark stage the same in all, and writes
results/real_levers/<model>_<variant>.json; docs/tables.py's `real_levers` table reads them
(docs/notes/2026-12-25-real-faces.md). The weights are changed as multiples of Opt's: the
identity prior as `reg` times the factor with `beta` and `delta` divided by it, so that only
alpha's prior changes.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

ALL = ("identity", "expression", "albedo", "pose", "light")
NAMES = ("all", "it2", "land10", "reg10", "reg100", "delta10", "delta100", "eapl", "idapl", "apl")


def variants(weights) -> dict:
    """variant -> changes of OptSettings."""
    def scaled(**k):
        return {"parts": ALL, "weights": dataclasses.replace(weights, **k)}

    out = {
        "all": {"parts": ALL},
        "it2": {"parts": ALL, "iterations": 2},
        "land10": scaled(land=weights.land * 10),
        "reg10": scaled(reg=weights.reg * 10, beta=weights.beta / 10, delta=weights.delta / 10),
        "reg100": scaled(reg=weights.reg * 100, beta=weights.beta / 100,
                         delta=weights.delta / 100),
        "delta10": scaled(delta=weights.delta * 10),
        "delta100": scaled(delta=weights.delta * 100),
        "eapl": {"parts": ("expression", "albedo", "pose", "light")},
        "idapl": {"parts": ("identity", "albedo", "pose", "light")},
        "apl": {"parts": ("albedo", "pose", "light")},
    }
    assert tuple(out) == NAMES
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="ict")
    ap.add_argument("--variants", nargs="+", choices=NAMES, default=list(NAMES))
    ap.add_argument("--quick", action="store_true", help="a few items per study")
    ap.add_argument("--output", type=Path,
                    default=Path(__file__).parent / "results" / "real_levers")
    args = ap.parse_args()

    from mi_face.bench.real import run
    from mi_face.fitting import OPT_WEIGHTS, FitSettings
    from mi_face.model.importers import load_model

    model = load_model(args.model)
    table = variants(OPT_WEIGHTS)
    print("| variant | AFLW 3D NME (landmarks -> opt) | identity within / between, rank-1 |")
    print("|---|---|---|")
    for name in args.variants:
        out = args.output / f"{args.model}_{name}{'_quick' if args.quick else ''}.json"
        r = run(model, FitSettings().with_opt(**table[name]), quick=args.quick,
                studies=("aflw2000", "identity"), progress=lambda m: None, out=out)
        a, i = r["aflw2000"]["summary"], r["identity"]["summary"]["opt"]
        print(f"| {name} | {100 * a['landmarks']['nme_3d']:.2f} -> {100 * a['opt']['nme_3d']:.2f}"
              f" % | {i['ratio']:.3f}, {100 * i['rank1']:.1f} % |", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
