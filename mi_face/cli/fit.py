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
                   "person (with --each: images or folders, one or more people each)")
    f.add_argument("--each", action="store_true", help="fit every image on its own, in one "
                   "process: OUT/NAME/ per image, summary.csv, contact_sheet.png")
    f.add_argument("--landmarks", nargs="+", help="one iBUG .pts, (68, 2) text or JSON file "
                   "per image (default: detect the faces, `pip install mi_face[detect]`)")
    f.add_argument("--face", type=int, help="without --landmarks: fit only detected face K "
                   "(0 = the largest; default: every face of one image, each on its own)")
    f.add_argument("--detector", default="auto", help="the face detector: auto (MediaPipe's "
                   "dense points when installed and the model has their correspondence, else "
                   "dlib), dlib (68 points, pip install mi_face[detect]) or mediapipe (dense "
                   "points, pip install mi_face[dense])")
    f.add_argument("--model", default="builtin", help="builtin, ict, or an mi_face .npz")
    f.add_argument("--stages", default="landmarks,opt",
                   help="comma-separated subset of landmarks,opt,path,refine (path: Mitsuba's "
                   "differentiable path tracing after Opt; refine: per-vertex detail from "
                   "shading; neither a default: docs/fitting.md)")
    f.add_argument("--iterations", type=int, default=5, help="Opt's Gauss-Newton steps on "
                   "all parts, after 2 pose-only steps (more: 3-4x the time for 15, better on "
                   "some benchmarks and not others, docs/fitting.md)")
    f.add_argument("--optimizer", choices=["gn", "adam"], default="gn",
                   help="Gauss-Newton, or Adam on the same energy (for comparison; Adam shades "
                   "without --visibility and --robust)")
    f.add_argument("--opt-parts", default="identity,expression,albedo,pose,light",
                   help="what Opt may change, comma-separated from identity, expression, "
                   "albedo, pose, light (e.g. albedo,pose,light keeps the landmark stage's "
                   "shape)")
    f.add_argument("--visibility", choices=["off", "camera", "shadows", "bounce"],
                   help="what Opt's shading knows of occlusion: off (backface culling), "
                   "camera (+ ray-cast camera visibility), shadows (+ the face's own shadows; "
                   "the default), bounce (+ the light it reflects onto itself; "
                   "docs/fitting.md)")
    f.add_argument("--robust", choices=["on", "off"], help="Cauchy weights on Opt's "
                   "photometric residuals, so that what the model cannot explain (eyes, hair, "
                   "highlights, the background at the silhouette) does not pull the shape "
                   "(default on)")
    f.add_argument("--foreshortening", choices=["on", "off"], help="weigh Opt's photometric "
                   "residuals by each vertex's view cosine, so that grazing vertices at the "
                   "outline count by the pixels they cover (default off; docs/fitting.md)")
    f.add_argument("--gradient-sigma", type=float, metavar="PX", help="the scale of the image "
                   "gradient in Opt's Jacobian: a Gaussian of PX pixels keeps the pixel noise "
                   "out of the shape's steps (default 1; 0 = the exact Jacobian)")
    f.add_argument("--fit-focal", action="store_true", help="fit the focal length to the "
                   "landmarks first (from the EXIF or --fov camera, which a prior keeps it "
                   "near): for close photos of unknown focal length (docs/fitting.md)")
    f.add_argument("--albedo-detail", type=int, metavar="K", help="smooth skin-colour detail "
                   "Opt may add to the albedo (K manifold harmonics as melanin and blood "
                   "changes), so that blotches and redness do not pull the shape; default 24, "
                   "0: the albedo modes only (docs/fitting.md)")
    f.add_argument("--samples", type=int, default=2000, help="vertices per step (0: all)")
    f.add_argument("--refine-iterations", type=int, default=100)
    f.add_argument("--path-seconds", type=float, default=60.0, metavar="S",
                   help="the path stage's time budget per fit, after its first iteration "
                   "(which compiles the kernels); it stops earlier after 40 iterations")
    f.add_argument("--path-spp", type=int, default=4, help="the path stage's samples per "
                   "pixel and iteration")
    f.add_argument("--path-integrator", default="direct_projective",
                   help="direct_projective (direct light and shadows) or prb_projective (+ "
                   "interreflection; it fitted worse on the benchmark: docs/fitting.md)")
    f.add_argument("--landmark-noise", type=float, default=2.0, metavar="PX",
                   help="the landmarks' detection noise, which weighs them against the "
                   "model's prior in the landmark stage and against the photo in Opt and the "
                   "path stage: 2 for exact or sub-pixel landmarks, 4 for detections 2-4 px "
                   "off (benchmarks/landmark_precision.py)")
    f.add_argument("--fov", type=float, help="vertical field of view (degrees; default: the "
                   "photo's EXIF 35 mm equivalent focal length, else 25)")
    f.add_argument("--max-size", type=int, metavar="PX", help="fit larger photos with their "
                   "longer side reduced to this (default 1024; 0: never)")
    f.add_argument("--init", help="a `mi-face train` checkpoint: its encoder's prediction "
                   "starts the fit (MoFA + Opt; the landmark stage starts from it too); a "
                   "multi-level network's correctives are folded into the fitted model")
    f.add_argument("-o", "--output", required=True, help="output folder (written as a whole "
                   "when the fit ends)")
    f.add_argument("--overwrite", action="store_true", help="replace an output folder that "
                   "already holds files")
    f.add_argument("--json", action="store_true", help="print fit.json to stdout")
    f.set_defaults(func=cmd_fit)


def cmd_fit(args) -> int:
    from ..fitting import FitSettings, Fitter, PathSettings, RefineSettings
    from ..fitting.inputs import MAX_FIT_PX
    from ..fitting.photos import fit_each, fit_people
    from ..model.importers import load_model

    stages = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    if args.max_size is not None and (args.max_size < 0 or 0 < args.max_size < 16):
        raise ConfigError(f"--max-size must be 0 (never reduce) or at least 16, got "
                          f"{args.max_size}")
    if args.samples < 0:
        raise ConfigError(f"--samples must be 0 (all vertices) or a positive count, got "
                          f"{args.samples}")
    if args.face is not None and (args.face < 0 or args.landmarks):
        raise ConfigError("--face picks a detected face (0 = the largest); it needs no "
                          "--landmarks and a number >= 0")
    settings = FitSettings(stages=stages, opt_iterations=args.iterations,
                           optimizer=args.optimizer,
                           samples=None if args.samples == 0 else args.samples,
                           refine=RefineSettings(iterations=args.refine_iterations),
                           path=PathSettings(seconds=args.path_seconds, spp=args.path_spp,
                                             integrator=args.path_integrator),
                           sigma_px=args.landmark_noise,
                           **({"visibility": args.visibility} if args.visibility else {}),
                           **({"robust": args.robust == "on"} if args.robust else {}),
                           **({"foreshortening": args.foreshortening == "on"}
                              if args.foreshortening else {}),
                           **({"albedo_detail": args.albedo_detail}
                              if args.albedo_detail is not None else {}),
                           **({"gradient_sigma_px": args.gradient_sigma}
                              if args.gradient_sigma is not None else {}),
                           fit_focal=args.fit_focal,
                           opt_parts=tuple(p.strip() for p in args.opt_parts.split(",") if p))
    progress = progress_printer(args.json)
    with output_folder(args.output, args.overwrite) as out:  # checked and locked first
        model = load_model(args.model)
        max_size = MAX_FIT_PX if args.max_size is None else (args.max_size or None)
        det = None
        if not args.landmarks:
            from ..fitting.inputs import fit_detector

            det = fit_detector(args.detector, model)
            if args.detector == "auto":
                progress(f"detector: {det.name}")
        if args.each:
            if args.init:
                raise ConfigError("--init is not available with --each")
            summary = fit_each(args.images, out, model, settings, args.landmarks, det,
                               args.face, args.fov, max_size, progress,
                               show_bar=not args.json)
        else:
            people, camera = _people(args, det, max_size, progress, model)
            init = None
            if args.init:
                # One person (checked by _people): a multi-level network's start is a model
                # with the person's correctives folded in as well as its codes.
                from ..nets.inference import predict_start

                start = predict_start(args.init, model, camera,
                                      [o.image for o in people[0][1]])
                model = start.model

                def init(person):
                    return start.codes

            summaries, failed = fit_people(Fitter(model, camera), people, settings, out, init,
                                           progress)
            summary = summaries[0] if len(people) == 1 else {"faces": summaries,
                                                             "not_fitted": failed}
    if args.json:
        print_json(summary)
    elif args.each:
        print(f"fitted {summary['faces_fitted']} face(s) of {summary['images']} image(s) into "
              f"{args.output} (summary.csv, contact_sheet.png)")
    else:
        print(f"wrote the fit of {len(summaries)} face(s) to {args.output}")
    return 0


def _people(args, det, max_size, progress, model):
    """The people of a (non-batch) run and their camera: one person from the given landmark
    files, else the detected faces (`fitting.inputs.detected_people`), with a dense
    detector's points at the model's correspondence."""
    from ..fitting.inputs import detected_people, detector_correspondence, read_observations

    observations, camera, scales = read_observations(args.images, args.landmarks, args.fov,
                                                     max_size)
    for path, scale in zip(args.images, scales, strict=True):
        if scale != 1.0:
            print(f"{path}: fitted at {camera.width}x{camera.height} (scale {scale:.3g}); "
                  "the outputs are at that size", file=sys.stderr)
    names = [Path(p).stem for p in args.images]
    if len(set(names)) != len(names):
        names = [f"{n}_{i}" for i, n in enumerate(names)]
    if args.landmarks:
        return [(names, observations)], camera
    people = detected_people(observations, names, det, args.face, progress=progress,
                             correspondence=detector_correspondence(model, det))
    if args.init and len(people) > 1:
        raise ConfigError(f"--init starts one face, but {len(people)} were found; pick one "
                          "with --face K")
    return people, camera
