"""Does a photo's framing change the fit? The same faces in photos 1, 2 and 4 times as wide.

    python benchmarks/framing.py [--model builtin ict] [--cases 6] [--canvas 1 2 4]
                                 [--zoom 2 4] [--sigma-with-zoom] [--spp 128] [--tag _before]

A real photo frames a face in much more than the 240 px crop of mi_face's corpora: a face of
200 px in a 1024 px photo. Here the bench-fit faces (`mi-face bench fit --background
environment`: random people, poses and HDR light, the map behind them) are path traced by a
camera of the corpora's focal length on a canvas `--canvas` times as wide and high, so that
each face has the same size in pixels and the extra area shows the scene around it; with
`--zoom z` also by a camera of z times the focal length on a canvas z times as wide (the same
view, the face z times as large in pixels: a higher-resolution photo; `--sigma-with-zoom`
reads Opt's image gradient from the image smoothed by z px there instead of 1). Each is fitted by
`mi-face fit`'s defaults (landmarks, Opt) from its exact landmarks; the geometric error over
the face area and the inner face against the mean face's, per stage. A fit that does not
depend on the framing scores the same in every view (up to the path tracer's noise). Writes
results/framing<tag>.json and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def run_model(spec: str, cases: int, views: list[tuple[int, int]], spp: int,
              sigma_with_zoom: bool = False) -> dict:
    """`views`: (canvas, zoom) pairs: a camera of zoom x the corpora's focal length on a
    canvas 240 x canvas px wide and high."""
    from mi_face.camera import Camera
    from mi_face.data.synthetic import make_case
    from mi_face.fitting import FitSettings, Fitter, Observation
    from mi_face.metrics import geometric_error, inner_face_mask
    from mi_face.model.importers import load_model
    from mi_face.resources import envmap_files

    model = load_model(spec)
    crop = Camera.from_fov(240, 240, 25)
    envmaps = envmap_files()
    out = {"model": model.name, "cases": cases, "spp": spp, "views": {}}
    for k, z in views:
        W = 240 * k
        camera = Camera(W, W, z * crop.fx, z * crop.fy, W / 2, W / 2)
        rng = np.random.default_rng(0)  # the same people, poses and light at every canvas
        fitter = Fitter(model, camera)
        rows = []
        for i in range(cases):
            case = make_case(model, camera, rng, envmaps, spp=spp,
                             background_kind="environment")
            inner = inner_face_mask(model, case.vertices)
            mean = model.mean_shape.astype(np.float64)
            row = {"mean face": [geometric_error(model, mean, case.vertices),
                                 geometric_error(model, mean, case.vertices, inner)]}
            settings = FitSettings().with_opt(gradient_sigma_px=float(z)) if sigma_with_zoom \
                else FitSettings()
            r = fitter.fit([Observation(case.image, case.landmarks, case.confidence.copy())],
                           settings, progress=lambda m: None)
            for stage, (_, Vs, _) in r.snapshots.items():
                row[stage] = [geometric_error(model, Vs[0], case.vertices),
                              geometric_error(model, Vs[0], case.vertices, inner)]
            rows.append(row)
            print(f"  {model.name}, {W} px, zoom {z}, case {i + 1}/{cases}: " + ", ".join(
                f"{s} {a:.2f} / {b:.2f} mm" for s, (a, b) in row.items()), flush=True)
        out["views"][f"{k}x{z}"] = rows
    return out


def table(result: dict) -> str:
    lines = ["| model | photo | the face's size in pixels | mean face (mm, full / inner) | "
             "landmarks | opt | Opt worse than the landmark stage |", "|" + "---|" * 7]
    for m in result["models"]:
        for view, rows in m["views"].items():
            k, z = map(int, view.split("x"))
            mean = {s: np.mean([r[s] for r in rows], 0) for s in rows[0]}
            worse = np.mean([r["opt"][0] > r["landmarks"][0] for r in rows])
            size = "the corpora's" if z == 1 else f"{z}x the corpora's"
            lines.append(f"| {m['model']} | {240 * k} x {240 * k} px | {size} | " + " | ".join(
                f"{mean[s][0]:.2f} / {mean[s][1]:.2f}" for s in ("mean face", "landmarks",
                                                                 "opt")) +
                f" | {100 * worse:.0f} % |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", default=["builtin", "ict"])
    ap.add_argument("--cases", type=int, default=6)
    ap.add_argument("--canvas", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--zoom", type=int, nargs="*", default=[])
    ap.add_argument("--sigma-with-zoom", action="store_true",
                    help="Opt's image gradient smoothed by z px at zoom z (default 1 px)")
    ap.add_argument("--spp", type=int, default=128)
    ap.add_argument("--tag", default="")
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()
    if args.cases < 1 or min(args.canvas + args.zoom) < 1 or args.spp < 1:
        ap.error("--cases, --canvas, --zoom and --spp must be at least 1")

    from mi_face.fileio import atomic_write_text

    views = [(k, 1) for k in args.canvas] + [(z, z) for z in args.zoom]
    result = {"models": [run_model(m, args.cases, views, args.spp, args.sigma_with_zoom)
                         for m in args.model]}
    args.output.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.output / f"framing{args.tag}.json", json.dumps(result, indent=1))
    print(table(result))
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
