"""The `mi-face` command line: parses arguments, calls the API, prints. No logic of its own.

Every user mistake raises a `MiFaceError`, printed here as one line with a non-zero exit code.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from .errors import ConfigError, MiFaceError


def _print_json(obj) -> None:
    print(json.dumps(obj, indent=1))


def _print_metrics(res: dict, as_json: bool) -> None:
    if as_json:
        _print_json(res)
        return
    for k, v in res.items():
        print(f"{k:>18}: {v:.4f}" if isinstance(v, float) else f"{k:>18}: {v}")


def cmd_doctor(args) -> int:
    from .doctor import format_report, report

    r = report()
    _print_json(r) if args.json else print(format_report(r))
    return 0 if r["ok"] else 3


def cmd_model_import(args) -> int:
    from .model.importers import import_model

    model = import_model(args.format, args.path, landmarks=args.landmarks,
                         blendshapes=args.blendshapes, units=args.units, area=args.area)
    model.save(args.output)
    info = model.info()
    if args.json:
        _print_json({"output": str(args.output), **info})
    else:
        print(f"wrote {args.output}: {info['vertices']} vertices, {info['triangles']} triangles, "
              f"{info['identity_modes']}/{info['expression_modes']}/{info['albedo_modes']} "
              f"identity/expression/albedo modes (from {info['source_units']})")
        if not model.landmarks_defined.all():
            print(f"note: {int((~model.landmarks_defined).sum())} of 68 landmarks undefined; "
                  "pass --landmarks FILE to define them")
    return 0


def cmd_model_info(args) -> int:
    from .model.importers import load_model

    info = load_model(args.model).info()
    if args.json:
        _print_json(info)
        return 0
    for k, v in info.items():
        if k == "landmarks":
            v = f"{sum(i >= 0 for i in v)} of 68 defined"
        elif k == "expression_names":
            v = ", ".join(v) if len(v) <= 12 else ", ".join(v[:12]) + f", ... ({len(v)})"
        print(f"{k:>20}: {v}")
    return 0


def _code_for(model, args):
    import numpy as np

    layout = model.layout()
    code = layout.load(args.code) if args.code else layout.default()
    if args.yaw is not None:
        code.rotation = code.rotation + np.radians([0.0, args.yaw, 0.0])
    return code


def cmd_render(args) -> int:
    from .camera import Camera
    from .data.images import auto_expose, write_image
    from .integrators.render import render_image
    from .model.importers import load_model

    if args.spp < 1 or args.max_depth < 1 or args.size < 8:
        raise ConfigError("--spp and --max-depth must be at least 1, --size at least 8")
    model = load_model(args.model)
    code = _code_for(model, args)
    camera = Camera.from_fov(args.size, args.size, fov_y_deg=args.fov)
    env = None
    if args.envmap:
        from .integrators import path

        env = path.Environment.from_file(args.envmap, scale=args.envmap_scale)
    img = render_image(model, code, camera, args.integrator, env, spp=args.spp,
                       max_depth=args.max_depth, seed=args.seed)
    out = Path(args.output)
    targets = [out] if out.suffix else [out.with_suffix(".exr"), out.with_suffix(".png")]
    for t in targets:
        write_image(t, auto_expose(img) if t.suffix.lower() == ".png" and args.expose else img)
    print("wrote " + ", ".join(map(str, targets)))
    return 0


def cmd_model_export(args) -> int:
    from .model.importers import load_model

    model = load_model(args.model)
    code = _code_for(model, args)
    V = model.shape(code.alpha, code.delta)
    model.export_mesh(args.output, V, model.albedo(code.beta))
    print(f"wrote {args.output}")
    return 0


def cmd_fit(args) -> int:
    import numpy as np

    from .camera import Camera
    from .data.images import read_image
    from .data.landmarks2d import check_landmarks, read_landmarks
    from .fitting import FitSettings, Observation, RefineSettings, fit, write_outputs
    from .model.importers import load_model

    if args.landmarks and len(args.landmarks) != len(args.images):
        raise ConfigError(f"{len(args.images)} images but {len(args.landmarks)} landmark files; "
                          "give one landmark file per image")
    stages = tuple(s.strip() for s in args.stages.split(",") if s.strip())
    settings = FitSettings(stages=stages, opt_iterations=args.iterations,
                           optimizer=args.optimizer,
                           samples=None if args.samples <= 0 else args.samples,
                           refine=RefineSettings(iterations=args.refine_iterations),
                           sigma_px=args.landmark_noise)
    model = load_model(args.model)
    observations, camera = [], None
    for i, path in enumerate(args.images):
        img = read_image(path)
        H, W = img.shape[:2]
        if min(H, W) < 16:
            raise ConfigError(f"{path}: {W}x{H} is too small to fit a face")
        cam = Camera.from_fov(W, H, args.fov)
        if camera is not None and (cam.width, cam.height) != (camera.width, camera.height):
            raise ConfigError("all images of one fit must have the same size")
        camera = cam
        pts = conf = None
        if args.landmarks:
            pts, conf = read_landmarks(args.landmarks[i])
            pts, conf = check_landmarks(pts, conf, args.landmarks[i], img.shape)
        observations.append(Observation(img, pts, conf))
    progress = (lambda m: print(m, file=sys.stderr)) if args.json else print
    init = None
    if args.init:
        import torch

        from .nets.train import load_encoder

        encoder, enc_model, enc_camera, _ = load_encoder(args.init)
        if enc_model.layout().size != model.layout().size:
            raise ConfigError("--init: the checkpoint was trained for another model")
        if (enc_camera.width, enc_camera.height) != (camera.width, camera.height):
            raise ConfigError(f"--init: the encoder expects {enc_camera.width}x"
                              f"{enc_camera.height} images")
        with torch.no_grad():
            imgs = torch.from_numpy(np.stack([o.image for o in observations]))
            init = encoder(imgs.permute(0, 3, 1, 2).contiguous()).double().numpy()
    result = fit(model, camera, observations, settings, init=init, progress=progress)
    names = [Path(p).stem for p in args.images]
    if len(set(names)) != len(names):
        names = [f"{n}_{i}" for i, n in enumerate(names)]
    summary = write_outputs(args.output, model, camera, observations, result, names, settings)
    if args.json:
        _print_json(summary)
    else:
        print(f"wrote {len(summary['files']) + 1} files to {args.output}")
    return 0


def cmd_bench_fit(args) -> int:
    from .fitting import FitSettings
    from .fitting.benchmark import run, table
    from .model.importers import load_model
    from .resources import shared_data_dir

    if args.cases < 1 or args.spp < 1:
        raise ConfigError("--cases and --spp must be at least 1")
    data = shared_data_dir()
    envmaps = sorted((data / "envmaps").glob("*.hdr")) if data and not args.sh_only else []
    settings = FitSettings(opt_iterations=args.iterations, optimizer=args.optimizer,
                           samples=None if args.samples <= 0 else args.samples)
    progress = (lambda m: print(m, file=sys.stderr)) if args.json else print
    models = args.model or ["builtin"]
    results = []
    for name in models:
        model = load_model(name)
        tag = "" if args.renderer == "path" else f"_{args.renderer}"
        out = Path(args.output) / f"fit_{name.replace('/', '_')}{tag}.json" \
            if args.output else None
        progress(f"{model.name}: {args.cases} cases at {args.size}x{args.size}, "
                 f"{args.renderer}" + (f" {args.spp} spp" if args.renderer == "path" else ""))
        res = run(model, args.cases, args.size, args.spp, envmaps, args.seed, settings,
                  progress, out, renderer=args.renderer)
        results.append(res)
        if not args.json:
            print(table(res))
    if args.json:
        _print_json([{k: v for k, v in r.items() if k != "rows"} for r in results])
    return 0


def cmd_corpus(args) -> int:
    from .data.corpus import generate

    m = generate(args.output, args.images, args.model, args.size, args.spp, args.shard_size,
                 args.seed, args.workers, envmaps=not args.sh_only, renderer=args.renderer)
    print(f"corpus of {m['images']} images in {args.output}")
    return 0


def cmd_train(args) -> int:
    import dataclasses

    from .nets.train import TrainConfig, train

    cfg = TrainConfig.load(args.config)
    overrides = {k: v for k, v in (("steps", args.steps), ("out", args.output)) if v}
    cfg = dataclasses.replace(cfg, **overrides)
    summary = train(cfg, resume=args.resume)
    print(f"trained {summary['steps']} steps in {summary['seconds']:.1f} s; "
          f"checkpoint {summary['checkpoint']}")
    return 0


def cmd_eval(args) -> int:
    from .data.corpus import Corpus
    from .nets.evaluate import evaluate
    from .nets.train import load_encoder

    encoder, model, camera, _ = load_encoder(args.checkpoint)
    res = evaluate(encoder, model, camera, Corpus(args.data), args.images)
    _print_metrics(res, args.json)
    return 0


def cmd_export_encoder(args) -> int:
    from .nets.train import export_encoder

    out = export_encoder(args.checkpoint, args.output)
    print(f"encoder of {args.checkpoint} -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0


def cmd_mesh_ae_data(args) -> int:
    from .model.importers import load_model
    from .nets.mesh.data import generate

    def progress(i, n):
        if i == n or i % max(1, n // 10) == 0:
            print(f"  {i}/{n} identities", file=sys.stderr)

    ds = generate(load_model(args.model), args.identities, args.intensities,
                  args.identity_scale, args.decimation, args.seed, progress,
                  args.prior_expressions)
    ds.save(args.output)
    print(f"{len(ds)} meshes of {ds.n_vertices} vertices, {len(ds.label_names)} expression "
          f"classes -> {args.output}")
    return 0


def cmd_mesh_ae_train(args) -> int:
    import dataclasses

    from .nets.mesh.train import MeshAEConfig, train

    cfg = MeshAEConfig.load(args.config)
    overrides = {k: v for k, v in (("epochs", args.epochs), ("out", args.output)) if v}
    cfg = dataclasses.replace(cfg, **overrides)
    cfg.check()
    res = train(cfg, resume=args.resume,
                progress=(lambda m: print(m, file=sys.stderr)) if args.json else print)
    if args.json:
        _print_json(res)
    return 0


def cmd_mesh_ae_eval(args) -> int:
    from .nets.mesh.train import evaluate

    res = evaluate(args.checkpoint, args.split)
    _print_metrics(res, args.json)
    return 0


def cmd_mesh_ae_sample(args) -> int:
    from .nets.mesh.outputs import write_samples

    res = write_samples(args.checkpoint, args.output, args.n, args.seed)
    _print_json(res) if args.json else print(f"{res['meshes']} samples -> {args.output}")
    return 0


def cmd_mesh_ae_interpolate(args) -> int:
    from .nets.mesh.outputs import write_interpolation

    res = write_interpolation(args.checkpoint, args.output, args.source, args.target,
                              args.steps, args.part)
    if args.json:
        _print_json(res)
        return 0
    for r in res["parts"] or []:
        print(f"part {r['part']}: {100 * r['inside_share']:.0f} % of the change inside its "
              f"region ({100 * r['area_share']:.0f} % of the vertices)")
    print(f"sequences -> {args.output}")
    return 0


def cmd_validate(args) -> int:
    from .validation import run

    res = run(args.output, quick=args.quick,
              progress=(lambda m: print(m, file=sys.stderr)) if args.json else print)
    if args.json:
        _print_json(res)
    return 0


def cmd_demo(args) -> int:
    from .demo import run

    run(args.output, size=args.size, spp=args.spp, n_samples=args.samples, seed=args.seed)
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="mi-face", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("doctor", help="report versions, LLVM, variant, threads, data")
    d.add_argument("--json", action="store_true")
    d.set_defaults(func=cmd_doctor)

    m = sub.add_parser("model", help="import, inspect and export face models")
    msub = m.add_subparsers(dest="model_command", required=True)
    mi_ = msub.add_parser("import", help="convert a face model to mi_face's .npz")
    mi_.add_argument("format", choices=["ict", "bfm2009", "bfm2017", "flame", "sfm"])
    mi_.add_argument("path", help="model file or folder")
    mi_.add_argument("-o", "--output", required=True, type=Path)
    mi_.add_argument("--landmarks", help="landmark index file (BFM, FLAME, SFM)")
    mi_.add_argument("--blendshapes", help="eos expression blendshapes .bin (SFM)")
    mi_.add_argument("--units", choices=["mm", "cm", "m", "um"], help="override unit detection")
    mi_.add_argument("--area", choices=["full", "narrow"], help="ICT: keep only a face area")
    mi_.add_argument("--json", action="store_true")
    mi_.set_defaults(func=cmd_model_import)
    mn = msub.add_parser("info", help="counts, units and landmarks of a model")
    mn.add_argument("model", help="builtin, ict, or an mi_face .npz")
    mn.add_argument("--json", action="store_true")
    mn.set_defaults(func=cmd_model_info)
    me = msub.add_parser("export", help="write a face of the model as PLY/OBJ")
    me.add_argument("model", help="builtin, ict, or an mi_face .npz")
    me.add_argument("-o", "--output", required=True)
    me.add_argument("--code", help="code JSON (default: the mean face)")
    me.add_argument("--yaw", type=float, help=argparse.SUPPRESS)
    me.set_defaults(func=cmd_model_export)

    r = sub.add_parser("render", help="render a model + code")
    r.add_argument("--model", default="builtin", help="builtin, ict, or an mi_face .npz")
    r.add_argument("--code", help="code JSON (default: the mean face, frontal)")
    r.add_argument("--integrator", choices=["point", "raster", "path"], default="path",
                   help="point: MoFA's decoder (splatted); raster: the same model per pixel; "
                        "path: Mitsuba's path tracer (default)")
    r.add_argument("--size", type=int, default=256)
    r.add_argument("--fov", type=float, default=25.0, help="vertical field of view (degrees)")
    r.add_argument("--spp", type=int, default=64)
    r.add_argument("--max-depth", type=int, default=8)
    r.add_argument("--seed", type=int, default=0, help="path tracer seed")
    r.add_argument("--envmap", help="HDR/EXR environment map (default: the code's SH light)")
    r.add_argument("--envmap-scale", type=float, default=1.0)
    r.add_argument("--yaw", type=float, help="extra yaw in degrees")
    r.add_argument("--expose", action="store_true", help="auto-expose the PNG")
    r.add_argument("-o", "--output", required=True, help="OUT.exr, OUT.png, or OUT for both")
    r.set_defaults(func=cmd_render)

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
    f.add_argument("--init", help="a `mi-face train` checkpoint: its encoder's prediction "
                   "starts the fit (MoFA + Opt; the landmark stage starts from it too)")
    f.add_argument("-o", "--output", required=True, help="output folder")
    f.add_argument("--json", action="store_true", help="print fit.json to stdout")
    f.set_defaults(func=cmd_fit)

    b = sub.add_parser("bench", help="benchmarks")
    bsub = b.add_subparsers(dest="bench_command", required=True)
    bf = bsub.add_parser("fit", help="synthetic fitting benchmark (path-traced cases with "
                         "known truth)")
    bf.add_argument("--model", nargs="+", help="models (default builtin; e.g. builtin ict)")
    bf.add_argument("--cases", type=int, default=10)
    bf.add_argument("--size", type=int, default=240)
    bf.add_argument("--spp", type=int, default=256)
    bf.add_argument("--iterations", type=int, default=5)
    bf.add_argument("--optimizer", choices=["gn", "adam"], default="gn")
    bf.add_argument("--samples", type=int, default=2000)
    bf.add_argument("--seed", type=int, default=0)
    bf.add_argument("--sh-only", action="store_true", help="random SH light instead of the "
                    "HDR maps")
    bf.add_argument("--renderer", choices=["path", "raster"], default="path",
                    help="what renders the cases: Mitsuba path tracing (the ground truth) or "
                    "the raster reference of mi_face's own image formation (no model error)")
    bf.add_argument("-o", "--output", help="folder for fit_<model>.json")
    bf.add_argument("--json", action="store_true")
    bf.set_defaults(func=cmd_bench_fit)

    from .data.corpus import RENDERERS

    c = sub.add_parser("corpus", help="render a synthetic training corpus (resumable)")
    c.add_argument("-o", "--output", required=True)
    c.add_argument("--images", type=int, default=256)
    c.add_argument("--model", default="builtin")
    c.add_argument("--size", type=int, default=240)
    c.add_argument("--spp", type=int, default=64)
    c.add_argument("--shard-size", type=int, default=32)
    c.add_argument("--workers", type=int, default=1, help="rendering processes")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--sh-only", action="store_true", help="random SH light only")
    c.add_argument("--renderer", default="path", choices=RENDERERS,
                   help="raster: mi_face's own SH-Lambertian image formation, no model error "
                        "(the thesis' synthetic experiment); path: Mitsuba path tracing")
    c.set_defaults(func=cmd_corpus)

    t = sub.add_parser("train", help="self-supervised MoFA training from a config")
    t.add_argument("--config", required=True, help="TOML (or YAML) file, see README")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    t.add_argument("--steps", type=int, help="override the config's steps")
    t.add_argument("-o", "--output", help="override the config's output folder")
    t.set_defaults(func=cmd_train)

    e = sub.add_parser("eval", help="evaluate a checkpoint on a corpus with ground truth")
    e.add_argument("checkpoint")
    e.add_argument("data", help="corpus folder")
    e.add_argument("--images", type=int, help="first N images only")
    e.add_argument("--json", action="store_true")
    e.set_defaults(func=cmd_eval)

    x = sub.add_parser("export-encoder", help="write a checkpoint's encoder alone (weights, "
                       "config, corpus manifest; no optimizer state) for eval, fit --init, init")
    x.add_argument("checkpoint")
    x.add_argument("-o", "--output", required=True, help="the encoder file (.pt)")
    x.set_defaults(func=cmd_export_encoder)

    ma = sub.add_parser("mesh-ae", help="mesh autoencoders: CoMA, FeaStNet AE/VAE, LWAE, PCA")
    masub = ma.add_subparsers(dest="mesh_ae_command", required=True)
    mad = masub.add_parser("data", help="sample a mesh dataset from a face model")
    mad.add_argument("--model", default="builtin")
    mad.add_argument("--identities", type=int, default=60)
    mad.add_argument("--intensities", type=int, default=2,
                     help="random strengths per named expression")
    mad.add_argument("--identity-scale", type=float, default=0.8, help="identity sigma")
    mad.add_argument("--decimation", type=float, default=4.0,
                     help="keep 1/D of the face vertices (1: all)")
    mad.add_argument("--prior-expressions", type=float, metavar="SCALE",
                     help="per identity, --intensities expressions drawn from the model's "
                     "prior at this scale (several at once) instead of the named ones")
    mad.add_argument("--seed", type=int, default=0)
    mad.add_argument("-o", "--output", required=True, help="dataset .npz")
    mad.set_defaults(func=cmd_mesh_ae_data)
    mat = masub.add_parser("train", help="train one model from a config (resumable)")
    mat.add_argument("--config", required=True, help="TOML (or YAML) [mesh_ae] table")
    mat.add_argument("--resume", action="store_true")
    mat.add_argument("--epochs", type=int, help="override the config's epochs")
    mat.add_argument("-o", "--output", help="override the config's output folder")
    mat.add_argument("--json", action="store_true", help="print the test metrics as JSON")
    mat.set_defaults(func=cmd_mesh_ae_train)
    mae = masub.add_parser("eval", help="per-vertex error (mm) on the test split")
    mae.add_argument("checkpoint")
    mae.add_argument("--split", help="interpolation or extrapolation:<expression>")
    mae.add_argument("--json", action="store_true")
    mae.set_defaults(func=cmd_mesh_ae_eval)
    mas = masub.add_parser("sample", help="decode meshes from the prior (PLY + PNG grid)")
    mas.add_argument("checkpoint")
    mas.add_argument("-n", type=int, default=8)
    mas.add_argument("--seed", type=int, default=0)
    mas.add_argument("-o", "--output", required=True)
    mas.add_argument("--json", action="store_true")
    mas.set_defaults(func=cmd_mesh_ae_sample)
    mai = masub.add_parser("interpolate", help="move part codes (LWAE) or the code from one "
                           "test mesh to another; renders, heat maps, locality")
    mai.add_argument("checkpoint")
    mai.add_argument("--source", type=int, default=0, help="test-mesh number")
    mai.add_argument("--target", type=int, default=1, help="test-mesh number")
    mai.add_argument("--steps", type=int, default=9)
    mai.add_argument("--part", type=int, help="one part only (LWAE)")
    mai.add_argument("-o", "--output", required=True)
    mai.add_argument("--json", action="store_true")
    mai.set_defaults(func=cmd_mesh_ae_interpolate)

    v = sub.add_parser("validate", help="measure the simplified image formation against "
                       "path tracing (sphere, SH truncation, faces)")
    v.add_argument("-o", "--output", default="validation_out", help="folder for results.json, "
                   "summary.md, error maps and plots")
    v.add_argument("--quick", action="store_true", help="small sizes (under a minute)")
    v.add_argument("--json", action="store_true", help="print results.json to stdout")
    v.set_defaults(func=cmd_validate)

    dm = sub.add_parser("demo", help="render and export the built-in face model")
    dm.add_argument("-o", "--output", default="demo_out")
    dm.add_argument("--size", type=int, default=256)
    dm.add_argument("--spp", type=int, default=64)
    dm.add_argument("--samples", type=int, default=3)
    dm.add_argument("--seed", type=int, default=0)
    dm.set_defaults(func=cmd_demo)
    return p


def run_reporting_errors(func, prog: str = "mi-face") -> int:
    """func()'s exit code, with a user's mistake (`MiFaceError`) or Ctrl-C printed as one
    line under the program's name instead of a traceback: for `mi-face` and the scripts in
    benchmarks/ alike."""
    try:
        return func()
    except MiFaceError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into a reader that stopped (e.g. `| head`)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return run_reporting_errors(lambda: args.func(args))


if __name__ == "__main__":
    sys.exit(main())
