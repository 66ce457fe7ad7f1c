"""`mi-face bench fit` (the synthetic fitting benchmark) and `mi-face bench real` (real faces)."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from ..fileio import check_results_folder
from .common import print_json, progress_printer
from .fit_options import add_fit_options, settings_from_args, settings_tag

# `bench real`'s studies (bench.real.STUDIES, not imported here: it loads the fitting stack)
STUDIES_DEFAULT = "detectors,aflw2000,identity"


def register(sub) -> None:
    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench_command", required=True)
    bf = bsub.add_parser("fit", help="synthetic fitting benchmark (path-traced cases with "
                         "known truth)")
    bf.add_argument("--model", nargs="+", help="models (default builtin; e.g. builtin ict)")
    bf.add_argument("--cases", type=int, default=10)
    bf.add_argument("--size", type=int, default=240)
    bf.add_argument("--spp", type=int, default=256)
    # every shared fitting option given adds itself to the JSON's name: _vis-off, ...
    add_fit_options(bf)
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

    br = bsub.add_parser("real", help="the fit on real photos: detectors on 300-W, 3D "
                         "landmarks on AFLW2000-3D, identity across video frames and photo "
                         "sets (reads ../shared/data/real)")
    br.add_argument("--model", default="ict", help="the model fitted (default ict)")
    br.add_argument("--detector", default="auto", help="the detector the fits use (auto, "
                    "dlib or mediapipe; as for mi-face fit)")
    br.add_argument("--studies", default=STUDIES_DEFAULT, help="which studies "
                    "to run, comma-separated (the JSON's name gains the others' absence)")
    br.add_argument("--quick", action="store_true", help="a few items per study (a minute; "
                    "for CI), not the recorded results")
    add_fit_options(br)
    br.add_argument("--init", help="a MoFA encoder checkpoint whose prediction starts every "
                    "fit (the tables gain its own row; the JSON's name gains _init-NAME)")
    br.add_argument("-o", "--output", help="folder for real_<model>.json (the name gains "
                    "_quick and the fitting options given)")
    br.add_argument("--json", action="store_true")
    br.set_defaults(func=cmd_bench_real)


def cmd_bench_fit(args) -> int:
    from ..bench.synthetic import run, table
    from ..model.importers import load_model
    from ..resources import envmap_files

    if args.cases < 1 or args.spp < 1:
        raise ConfigError("--cases and --spp must be at least 1")
    envmaps = [] if args.sh_only else envmap_files()
    settings = settings_from_args(args)
    if args.output:
        check_results_folder(args.output)  # before the first case, not after it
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
            settings_tag(args)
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


def cmd_bench_real(args) -> int:
    from ..bench.real import run, table
    from ..model.importers import load_model

    settings = settings_from_args(args)
    if args.output:
        check_results_folder(args.output)
    progress = progress_printer(args.json)
    model = load_model(args.model)
    studies = tuple(s.strip() for s in args.studies.split(",") if s.strip())
    tag = ("_quick" if args.quick else "") + \
        ("" if args.studies == STUDIES_DEFAULT else f"_{'+'.join(studies)}") + \
        (f"_{args.detector}" if args.detector != "auto" else "") + settings_tag(args) + \
        (f"_init-{Path(args.init).stem}" if args.init else "")
    out = Path(args.output) / f"real_{args.model.replace('/', '_')}{tag}.json" \
        if args.output else None
    res = run(model, settings, args.detector, args.quick, progress=progress, out=out,
              studies=studies, init=args.init)
    if args.json:
        print_json({k: v for k, v in res.items() if k != "rows"})
    else:
        print(table(res))
    return 0
