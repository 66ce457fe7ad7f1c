"""`mi-face fit`: reconstruct a face from image(s)."""

from __future__ import annotations

import sys
from pathlib import Path

from ..errors import ConfigError
from ..fileio import output_folder
from .common import print_json, progress_printer


def register(sub) -> None:
    f = sub.add_parser("fit", help="reconstruct a face from image(s) by analysis-by-synthesis")
    f.add_argument("images", nargs="+", help="PNG/JPEG (sRGB) or EXR (linear) images of one "
                   "person")
    f.add_argument("--landmarks", nargs="+", help="one iBUG .pts, (68, 2) text or JSON file "
                   "per image")
    f.add_argument("--model", default="builtin", help="builtin, ict, or an mi_face .npz")
    f.add_argument("--stages", default="landmarks,opt,refine",
                   help="comma-separated subset of landmarks,opt,refine")
    f.add_argument("--iterations", type=int, default=5, help="Gauss-Newton steps (after 2 "
                   "pose-only steps)")
    f.add_argument("--optimizer", choices=["gn", "adam"], default="gn")
    f.add_argument("--samples", type=int, default=2000, help="vertices per step (0: all)")
    f.add_argument("--refine-iterations", type=int, default=100)
    f.add_argument("--landmark-noise", type=float, default=2.0, metavar="PX",
                   help="the landmarks' detection noise that the landmark stage assumes, which "
                   "balances them against the model's prior: 2 for exact or sub-pixel "
                   "landmarks, 4 for detections 2-4 px off (benchmarks/landmark_precision.py)")
    f.add_argument("--fov", type=float, default=25.0, help="vertical field of view (degrees)")
    f.add_argument("--max-size", type=int, metavar="PX", help="fit larger photos with their "
                   "longer side reduced to this (default 1024; 0: never)")
    f.add_argument("--init", help="a `mi-face train` checkpoint: its encoder's prediction "
                   "starts the fit (MoFA + Opt; the landmark stage starts from it too)")
    f.add_argument("-o", "--output", required=True, help="output folder (written as a whole "
                   "when the fit ends)")
    f.add_argument("--overwrite", action="store_true", help="replace an output folder that "
                   "already holds files")
    f.add_argument("--json", action="store_true", help="print fit.json to stdout")
    f.set_defaults(func=cmd_fit)


def cmd_fit(args) -> int:
    from ..fitting import FitSettings, RefineSettings, fit, read_observations, write_outputs
    from ..fitting.inputs import MAX_FIT_PX
    from ..model.importers import load_model

    stages = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    if args.max_size is not None and (args.max_size < 0 or 0 < args.max_size < 16):
        raise ConfigError(f"--max-size must be 0 (never reduce) or at least 16, got "
                          f"{args.max_size}")
    if args.samples < 0:
        raise ConfigError(f"--samples must be 0 (all vertices) or a positive count, got "
                          f"{args.samples}")
    settings = FitSettings(stages=stages, opt_iterations=args.iterations,
                           optimizer=args.optimizer,
                           samples=None if args.samples == 0 else args.samples,
                           refine=RefineSettings(iterations=args.refine_iterations),
                           sigma_px=args.landmark_noise)
    with output_folder(args.output, args.overwrite) as out:  # checked and locked first
        model = load_model(args.model)
        max_size = MAX_FIT_PX if args.max_size is None else (args.max_size or None)
        observations, camera, scales = read_observations(args.images, args.landmarks, args.fov,
                                                         max_size)
        for path, scale in zip(args.images, scales, strict=True):
            if scale != 1.0:
                print(f"{path}: fitted at {camera.width}x{camera.height} (scale {scale:.3g}); "
                      "the outputs are at that size", file=sys.stderr)
        init = None
        if args.init:
            from ..nets.inference import predict_codes

            init = predict_codes(args.init, model, camera, [o.image for o in observations])
        result = fit(model, camera, observations, settings, init=init,
                     progress=progress_printer(args.json))
        names = [Path(p).stem for p in args.images]
        if len(set(names)) != len(names):
            names = [f"{n}_{i}" for i, n in enumerate(names)]
        summary = write_outputs(out, model, camera, observations, result, names, settings)
    if args.json:
        print_json(summary)
    else:
        print(f"wrote {len(summary['files']) + 1} files to {args.output}")
    return 0
