"""Where a Gauss-Newton step of Opt spends its time, and what Opt costs per image.

    python benchmarks/opt_step.py [--model builtin ict] [--samples 500 1000 2000] [--repeats 7]

For a synthetic case of each model (rendered by the raster reference, fitted from its exact
landmarks), one full-code step (`stage="all"`) split into its parts, medians of `--repeats`
after a warm-up, side by side in one process: the linearisation (residuals and the exact
Jacobian: closed-form light and albedo columns, the geometric columns from one forward-mode
pass over the code's copies), J^T J and J^T F, and one energy evaluation (each step evaluates
two: the trial and the fresh samples' reference). Then Opt as `mi-face fit` runs it (2 pose +
5 full steps). Then, at 2000 samples, Opt with each kind of visibility and with the robust
weights (`--visibility`, `--robust`), side by side on the same case, and what one occlusion
refresh costs: the occluder's BVH build, and the rest (the mesh's render, the lanes' camera
and shadow rays) with the BVH kept. Writes
results/opt_step.json, opt_visibility.json and opt_occlusion.json and prints the tables.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
from image_formation import median_ms  # benchmarks/ is the script's folder


def step_row(model, camera, case, samples: int, repeats: int) -> dict:
    from mi_face.fitting import OPT_PHASES, FitSettings, GaussNewton, Observation
    from mi_face.fitting.gauss_newton import normal_equations
    from mi_face.fitting.landmark_init import fit_landmarks
    from mi_face.losses import image_tensor

    lay, s = model.layout(), model.layout().slices()
    f = fit_landmarks(model, camera, case.landmarks, case.confidence.copy())
    obs = Observation(case.image, case.landmarks, case.confidence.copy(), f.vertices)
    x = lay.join(f.code)
    free = np.concatenate([np.arange(s[p].start, s[p].stop) for p in OPT_PHASES["all"]])
    target = image_tensor(case.image)
    gn = GaussNewton(model, camera, samples=samples)
    lanes = gn.lanes(obs, x)
    F, J = gn.linearise(x, target, lanes, free)
    geometric = sum(s["alpha"].start <= k < s["delta"].stop
                    or s["rotation"].start <= k < s["translation"].stop for k in free)
    row = {"model": model.name, "vertices": model.n_vertices, "samples": samples,
           "rows": J.shape[0], "columns": J.shape[1], "geometric_columns": int(geometric),
           "linearise_ms": median_ms(lambda: gn.linearise(x, target, lanes, free), repeats),
           "normal_equations_ms": median_ms(lambda: normal_equations(J, F), repeats),
           "energy_ms": median_ms(lambda: gn.energy_of(x, target, lanes), repeats)}
    row["opt_ms"] = opt_ms(model, camera, case, FitSettings(stages=("landmarks", "opt")).with_opt(
        samples=samples, albedo_detail=0))
    return row


def opt_ms(model, camera, case, settings) -> float:
    """Median wall time of Opt in `mi-face fit` over 3 fits after a warm-up."""
    from mi_face.fitting import Fitter, Observation

    opt, fitter = [], Fitter(model, camera)
    for _ in range(4):  # the first one warms up
        r = fitter.fit([Observation(case.image, case.landmarks, case.confidence.copy())],
                       settings, progress=lambda m: None)
        opt.append(next(e["seconds"] for e in r.log if e["stage"] == "opt"))
    return 1e3 * float(np.median(opt[1:]))


def occlusion_row(model, camera, case, repeats: int) -> dict:
    """What one occlusion refresh of Opt costs at the defaults (shadows, 2000 samples): the
    occluder's BVH build for a changed shape (Mitsuba's), and the rest of the refresh (the
    mesh's render, the lanes' camera and shadow rays) with the BVH kept; medians of
    `repeats`."""
    from mi_face.fitting import GaussNewton, Observation
    from mi_face.fitting.landmark_init import fit_landmarks
    from mi_face.integrators.transfer import RayMesh

    f = fit_landmarks(model, camera, case.landmarks, case.confidence.copy())
    x = model.layout().join(f.code)
    gn = GaussNewton(model, camera, samples=2000, visibility="shadows")
    lanes = gn.lanes(Observation(case.image, case.landmarks, case.confidence.copy(),
                                 f.vertices), x)
    gn.occlusion(x, lanes)  # builds the BVH and compiles the kernels
    mesh = RayMesh(model.triangles, model.n_vertices, "occluder")  # the same build
    P = model.shape(f.code.alpha, f.code.delta)
    moved = iter(range(1, 10 ** 6))
    return {"model": model.name, "triangles": len(model.triangles),
            "lanes": int(len(np.unique(lanes.vertex_ids))),
            "bvh_ms": median_ms(lambda: mesh.set_positions(P + 0.01 * next(moved)), repeats),
            # the same code again: its mesh has not moved, so the BVH is kept
            "rays_ms": median_ms(lambda: gn.occlusion(x, lanes), repeats)}


def occlusion_table(rows: list) -> str:
    lines = ["| model | triangles | BVH build (a changed shape) | per triangle | lanes | "
             "the rest of the refresh (render, rays) |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['model']} | {r['triangles']} | {r['bvh_ms']:.1f} ms | "
                     f"{1e3 * r['bvh_ms'] / r['triangles']:.2f} us | {r['lanes']} | "
                     f"{r['rays_ms']:.1f} ms |")
    return "\n".join(lines)


# (visibility, robust weights, skin-colour detail harmonics); the last is today's default.
VISIBILITY = [("off", False, 0), ("camera", False, 0), ("shadows", False, 0), ("shadows", True, 0),
              ("bounce", True, 0), ("shadows", True, 24)]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", default=["builtin", "ict"])
    ap.add_argument("--samples", type=int, nargs="+", default=[500, 1000, 2000])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/opt_step.json"))
    args = ap.parse_args()

    from mi_face.camera import Camera
    from mi_face.data.synthetic import make_case
    from mi_face.fileio import atomic_write_text
    from mi_face.model.importers import load_model

    camera = Camera.from_fov(240, 240, 25)
    from mi_face.fitting import FitSettings

    rows, vis_rows, occ_rows = [], [], []
    for spec in args.model:
        model = load_model(spec)
        case = make_case(model, camera, np.random.default_rng(0), (), kind="raster")
        occ_rows.append(occlusion_row(model, camera, case, args.repeats))
        for samples in args.samples:
            rows.append(step_row(model, camera, case, samples, args.repeats))
            print(f"  {model.name}, {samples} samples: Opt {rows[-1]['opt_ms']:.0f} ms",
                  flush=True)
        for visibility, robust, detail in VISIBILITY:
            vis_rows.append({"model": model.name, "visibility": visibility, "robust": robust,
                             "albedo_detail": detail,
                             "opt_ms": opt_ms(model, camera, case, FitSettings(
                                 stages=("landmarks", "opt")).with_opt(
                                 visibility=visibility, robust=robust,
                                 albedo_detail=detail))})
            print(f"  {model.name}, visibility {visibility}, robust {robust}, albedo detail "
                  f"{detail}: Opt {vis_rows[-1]['opt_ms']:.0f} ms", flush=True)
    args.output.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.output, json.dumps(rows, indent=1))
    atomic_write_text(args.output.with_name("opt_visibility.json"),
                      json.dumps(vis_rows, indent=1))
    atomic_write_text(args.output.with_name("opt_occlusion.json"),
                      json.dumps(occ_rows, indent=1))
    print("\n| model | samples | J: rows x columns (geometric) | linearise | J^T J, J^T F "
          "| energy | Opt (2 + 5 steps) |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['model']} | {r['samples']} | {r['rows']} x {r['columns']} "
              f"({r['geometric_columns']}) | {r['linearise_ms']:.1f} ms | "
              f"{r['normal_equations_ms']:.1f} ms | {r['energy_ms']:.1f} ms | "
              f"{r['opt_ms']:.0f} ms |")
    print()
    print(visibility_table(vis_rows))
    print()
    print(occlusion_table(occ_rows))
    return 0


def visibility_table(rows: list) -> str:
    base = {r["model"]: r["opt_ms"] for r in rows if r["visibility"] == "off"
            and not r["robust"]}
    lines = ["| model | visibility | robust weights | skin-colour detail | Opt (2 + 5 steps) "
             "| vs off |", "|---|---|---|---|---|---|"]
    for r in rows:
        detail = r.get("albedo_detail", 0)
        lines.append(f"| {r['model']} | {r['visibility']} | {'on' if r['robust'] else 'off'} "
                     f"| {f'{detail} harmonics' if detail else 'off'} | {r['opt_ms']:.0f} ms "
                     f"| {r['opt_ms'] / base[r['model']]:.2f}x |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
