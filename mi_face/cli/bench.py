"""`mi-face bench fit`: the synthetic fitting benchmark."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from .common import print_json, progress_printer


def register(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench_command", required=True)
    bf = bsub.add_parser("fit", help="synthetic fitting benchmark (path-traced cases with "
                         "known truth)")
    bf.add_argument("--model", nargs="+", help="models (default builtin; e.g. builtin ict)")
    bf.add_argument("--cases", type=int, default=10)
    bf.add_argument("--size", type=int, default=240)
    bf.add_argument("--spp", type=int, default=256)
    bf.add_argument("--iterations", type=int, help="Opt's full Gauss-Newton steps (default "
                    "5, as for mi-face fit); the JSON's name gains _iterations-N")
    bf.add_argument("--optimizer", choices=["gn", "adam"], default="gn")
    bf.add_argument("--opt-parts", help="what Opt may change (as for mi-face fit); the JSON's "
                    "name gains _opt-PARTS")
    bf.add_argument("--visibility", choices=["off", "camera", "shadows", "bounce"],
                    help="what Opt's shading knows of occlusion (as for mi-face fit); the "
                    "JSON's name gains _vis-KIND")
    bf.add_argument("--robust", choices=["on", "off"], help="robust weights on Opt's "
                    "photometric residuals (as for mi-face fit); the JSON's name gains "
                    "_robust-on|off")
    bf.add_argument("--foreshortening", choices=["on", "off"], help="Opt's photometric "
                    "residuals weighed by view cosine (as for mi-face fit); the JSON's name "
                    "gains _foreshortening-on|off")
    bf.add_argument("--albedo-detail", type=int, metavar="K", help="Opt's skin-colour detail "
                    "harmonics (as for mi-face fit); the JSON's name gains _albedo-detail-K")
    bf.add_argument("--gradient-sigma", type=float, metavar="PX", help="the image gradient's "
                    "scale in Opt's Jacobian (as for mi-face fit); the JSON's name gains "
                    "_grad-sigma-PX")
    bf.add_argument("--stages", help="comma-separated stages (as for mi-face fit); the JSON's "
                    "name gains _stages-A+B")
    bf.add_argument("--path-seconds", type=float, help="the path stage's time budget per "
                    "fit (as for mi-face fit; with --stages ...,path); the JSON's name gains "
                    "_path-Ss")
    bf.add_argument("--samples", type=int, help="Opt's vertices per step (default 2000, 0: "
                    "all); the JSON's name gains _samples-N")
    bf.add_argument("--seed", type=int, default=0)
    bf.add_argument("--sh-only", action="store_true", help="random SH light instead of the "
                    "HDR maps")
    bf.add_argument("--renderer", choices=["path", "raster"], default="path",
                    help="what renders the cases: Mitsuba path tracing (the ground truth) or "
                    "the raster reference of mi_face's own image formation (no model error)")
    bf.add_argument("--background", choices=["noise", "environment"], default="noise",
                    help="behind the face: random noise, gradients or stripes, or the HDR map "
                    "itself as the camera sees it (a real scene; needs the HDR maps)")
    bf.add_argument("--appearance", choices=["model", "detailed"], default="model",
                    help="the faces' albedo: the model's albedo space, or that with detail "
                    "outside it (blotches, freckles, stubble, brow and iris colour, pores)")
    bf.add_argument("--head", choices=["face", "whole"], default="face",
                    help="what the cases show: the model's face area, or the whole head it "
                    "was cut from, with eyes, mouth interior and neck (ict); the JSON's name "
                    "gains _head-whole")
    bf.add_argument("--detector", help="also fit each case from this face detector's landmarks "
                    "(dlib; pip install mi_face[detect])")
    bf.add_argument("-o", "--output", help="folder for fit_<model>.json")
    bf.add_argument("--json", action="store_true")
    bf.set_defaults(func=cmd_bench_fit)


def cmd_bench_fit(args) -> int:
    from ..fitting import FitSettings
    from ..fitting.benchmark import run, table
    from ..model.importers import load_model
    from ..resources import envmap_files

    if args.cases < 1 or args.spp < 1:
        raise ConfigError("--cases and --spp must be at least 1")
    envmaps = [] if args.sh_only else envmap_files()
    parts = {} if not args.opt_parts else \
        {"opt_parts": tuple(p.strip() for p in args.opt_parts.split(",") if p)}
    if args.visibility:
        parts["visibility"] = args.visibility
    if args.robust:
        parts["robust"] = args.robust == "on"
    if args.foreshortening:
        parts["foreshortening"] = args.foreshortening == "on"
    if args.albedo_detail is not None:
        parts["albedo_detail"] = args.albedo_detail
    if args.gradient_sigma is not None:
        parts["gradient_sigma_px"] = args.gradient_sigma
    if args.stages:
        parts["stages"] = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    if args.path_seconds is not None:
        from ..fitting import PathSettings

        parts["path"] = PathSettings(seconds=args.path_seconds)
    if args.iterations is not None:
        parts["opt_iterations"] = args.iterations
    if args.samples is not None:
        parts["samples"] = None if args.samples <= 0 else args.samples
    settings = FitSettings(optimizer=args.optimizer, **parts)
    progress = progress_printer(args.json)
    models = args.model or ["builtin"]
    det = None
    if args.detector:
        from ..detect import detector

        det = detector(args.detector)
    results = []
    for name in models:
        model = load_model(name)
        head = None
        if args.head == "whole":
            from ..data.head import whole_head

            head = whole_head(name, model)
        tag = ("" if args.renderer == "path" else f"_{args.renderer}") + \
            (f"_{args.detector}" if args.detector else "") + \
            ("_envbg" if args.background == "environment" else "") + \
            ("_detail" if args.appearance == "detailed" else "") + \
            ("_head-whole" if head is not None else "") + \
            (f"_opt-{args.opt_parts.replace(',', '+')}" if args.opt_parts else "") + \
            (f"_vis-{args.visibility}" if args.visibility else "") + \
            (f"_robust-{args.robust}" if args.robust else "") + \
            (f"_foreshortening-{args.foreshortening}" if args.foreshortening else "") + \
            (f"_albedo-detail-{args.albedo_detail}" if args.albedo_detail is not None else "") + \
            (f"_grad-sigma-{args.gradient_sigma:g}" if args.gradient_sigma is not None
             else "") + \
            (f"_iterations-{args.iterations}" if args.iterations is not None else "") + \
            (f"_samples-{args.samples}" if args.samples is not None else "") + \
            (f"_stages-{'+'.join(settings.stages)}" if args.stages else "") + \
            (f"_path-{args.path_seconds:g}s" if args.path_seconds is not None else "")
        out = Path(args.output) / f"fit_{name.replace('/', '_')}{tag}.json" \
            if args.output else None
        progress(f"{model.name}: {args.cases} cases at {args.size}x{args.size}, "
                 f"{args.renderer}" + (f" {args.spp} spp" if args.renderer == "path" else ""))
        res = run(model, args.cases, args.size, args.spp, envmaps, args.seed, settings,
                  progress, out, renderer=args.renderer, detector=det,
                  background=args.background, appearance=args.appearance, head=head)
        results.append(res)
        if not args.json:
            print(table(res))
    if args.json:
        print_json([{k: v for k, v in r.items() if k != "rows"} for r in results])
    return 0
