"""What of a path-traced image stops Opt, one effect at a time (issue 25's question).

    python benchmarks/opt_image_gap.py [--model builtin] [--cases 10] [--spp 256]

The cases of `mi-face bench fit` (the same random stream: noise backgrounds, the HDR maps
rotated at random, exact landmarks). Each case's face is shown to Opt in several images that
add one effect at a time, the background and everything else unchanged:

- raster: mi_face's own image formation under the light's SH (no model error);
- raster + pixel noise: the same with i.i.d. Gaussian noise of the path tracer's level at the
  case's spp (its std measured per case from two path-traced renders of different seeds);
- path, SH-9 light: Mitsuba's path tracer (shadows, interreflections, pixel noise) under the
  HDR map's own 9-coefficient SH projection, the band-limited light Opt can represent;
- path, HDR light: the benchmark's image, the full HDR map.

Each image is fitted with Opt's image gradient taken from the image smoothed by 1 px (the
default, `OptSettings.gradient_sigma_px`) and from the bilinear interpolant itself (0). The
raster rows fit without visibility (their image has no shadows), the path rows with the
default's shadows. Reported: the geometric error over the face area and the inner face (95
mm), mm, mean over the cases, landmark stage -> Opt, and the share of cases Opt made worse.
Writes results/opt_image_gap_<model>.json and prints the table.
"""

from __future__ import annotations

import json

import numpy as np

IMAGES = ("raster", "raster + pixel noise", "path, SH-9 light", "path, HDR light")
GRADIENT_SIGMAS = (1.0, 0.0)


def main() -> int:
    from _opt_study import setup, study_parser

    ap = study_parser(__doc__.splitlines()[0], cases=10, spp=256)
    ap.set_defaults(model="builtin")
    args = ap.parse_args()

    from mi_face.data.synthetic import make_case
    from mi_face.fileio import atomic_write_text
    from mi_face.fitting import FitSettings, Observation
    from mi_face.integrators import path
    from mi_face.integrators.render import render_image
    from mi_face.metrics import geometric_error, inner_face_mask

    model, camera, fitter, envmaps = setup(args.model)
    rng = np.random.default_rng(0)
    runs = {(image, sigma): [] for image in IMAGES for sigma in GRADIENT_SIGMAS}
    lights, noise = [], []
    for i in range(args.cases):
        case = make_case(model, camera, rng, envmaps, spp=args.spp)
        lights.append(case.light)
        # the map's own SH (code_under put it in the code's gamma), as an environment
        scene = path.face_scene(model, case.code, camera,
                                path.Environment.from_gamma(case.code.gamma), spp=args.spp)
        sh_a, sh_b = path.render(scene, seed=1), path.render(scene, seed=2)
        sigma_noise = float(np.std((sh_a - sh_b)[case.mask]) / np.sqrt(2))
        noise.append(sigma_noise)
        raster = render_image(model, case.code, camera, "raster")
        faces = {"raster": raster,
                 "raster + pixel noise": raster + np.random.default_rng(i).normal(
                     0.0, sigma_noise, raster.shape),
                 "path, SH-9 light": sh_a, "path, HDR light": case.image}
        inner = inner_face_mask(model, case.vertices)
        for image in IMAGES:
            img = np.where(case.mask[..., None], faces[image], case.image).astype(np.float32)
            visibility = "off" if image.startswith("raster") else "shadows"
            for sigma in GRADIENT_SIGMAS:
                settings = FitSettings().with_opt(visibility=visibility,
                                                  gradient_sigma_px=sigma)
                r = fitter.fit([Observation(img, case.landmarks, case.confidence.copy())],
                               settings, progress=lambda m: None)
                runs[image, sigma].append([
                    [geometric_error(model, r.snapshots[s][1][0], case.vertices),
                     geometric_error(model, r.snapshots[s][1][0], case.vertices, inner)]
                    for s in ("landmarks", "opt")])
        print(f"  case {i + 1}/{args.cases} ({case.light}, pixel noise {sigma_noise:.4f})",
              flush=True)
    rows = []
    for (image, sigma), errors in runs.items():
        e = np.array(errors)  # cases, (landmarks, opt), (full, inner)
        rows.append({"image": image, "gradient_sigma_px": sigma, "errors_mm": e.tolist(),
                     "landmarks_mm": e[:, 0].mean(0).tolist(), "opt_mm": e[:, 1].mean(0).tolist(),
                     "opt_worse_share": float((e[:, 1, 0] > e[:, 0, 0]).mean())})
    result = {"model": model.name, "cases": args.cases, "spp": args.spp,
              "lights": sorted(set(lights)), "pixel_noise": noise, "rows": rows}
    args.output.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.output / f"opt_image_gap_{args.model}.json",
                      json.dumps(result, indent=1))
    print()
    print(table(result))
    return 0


def table(result: dict) -> str:
    f = lambda v: f"{v[0]:.2f} / {v[1]:.2f}"  # noqa: E731
    lines = [f"{result['model']}, {result['cases']} cases of `mi-face bench fit` ({result['spp']} "
             f"spp, pixel noise std {np.mean(result['pixel_noise']):.4f}), exact landmarks; "
             "full face / inner face (mm)", "",
             "| image of the face | Opt's image gradient | landmark stage | Opt after it "
             "| Opt worse than the landmark stage |", "|---|---|---|---|---|"]
    for r in result["rows"]:
        g = "smoothed, 1 px" if r["gradient_sigma_px"] else "bilinear (exact)"
        lines.append(f"| {r['image']} | {g} | {f(r['landmarks_mm'])} | {f(r['opt_mm'])} "
                     f"| {100 * r['opt_worse_share']:.0f} % |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, "opt_image_gap.py"))
