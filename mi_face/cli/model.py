"""`mi-face model import|info|export|correspondence`: face-model files and their metadata."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .common import code_for, print_json


def register(sub) -> None:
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
    mi_.add_argument("--overwrite", action="store_true", help="replace an existing file")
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
    me.add_argument("--overwrite", action="store_true", help="replace an existing file")
    me.add_argument("--yaw", type=float, help=argparse.SUPPRESS)
    me.set_defaults(func=cmd_model_export)
    mc = msub.add_parser("correspondence", help="measure where a dense detector's points sit "
                         "on a model (pip install mi_face[dense])")
    mc.add_argument("model", help="builtin, ict, or an mi_face .npz")
    mc.add_argument("--detector", default="mediapipe", help="a dense detector (mediapipe)")
    mc.add_argument("--views", type=int, default=24, help="path-traced faces to measure on")
    mc.add_argument("--size", type=int, default=320, help="their size (px)")
    mc.add_argument("--spp", type=int, default=64)
    mc.add_argument("--head", choices=["face", "whole"], default="face",
                    help="what the views show: the model's face area, or the whole head it "
                    "was cut from, with eyes, mouth interior and neck (ict; as photos do)")
    mc.add_argument("-o", "--output", type=Path, help="the JSON file (default: the user's "
                    "cache, where fits look for it)")
    mc.add_argument("--overwrite", action="store_true", help="replace an existing file")
    mc.add_argument("--json", action="store_true")
    mc.set_defaults(func=cmd_model_correspondence)


def cmd_model_import(args) -> int:
    from ..fileio import check_output_file
    from ..model.importers import import_model

    check_output_file(args.output, args.overwrite)  # before the import's work
    model = import_model(args.format, args.path, landmarks=args.landmarks,
                         blendshapes=args.blendshapes, units=args.units, area=args.area)
    model.save(args.output)
    info = model.info()
    if args.json:
        print_json({"output": str(args.output), **info})
    else:
        print(f"wrote {args.output}: {info['vertices']} vertices, {info['triangles']} triangles, "
              f"{info['identity_modes']}/{info['expression_modes']}/{info['albedo_modes']} "
              f"identity/expression/albedo modes (from {info['source_units']})")
        if not model.landmarks_defined.all():
            print(f"note: {int((~model.landmarks_defined).sum())} of 68 landmarks undefined; "
                  "pass --landmarks FILE to define them")
    return 0


def cmd_model_info(args) -> int:
    from ..model.importers import load_model

    info = load_model(args.model).info()
    if args.json:
        print_json(info)
        return 0
    for k, v in info.items():
        if k == "landmarks":
            v = f"{sum(i >= 0 for i in v)} of 68 defined"
        elif k == "expression_names":
            v = ", ".join(v) if len(v) <= 12 else ", ".join(v[:12]) + f", ... ({len(v)})"
        print(f"{k:>20}: {v}")
    return 0


def cmd_model_export(args) -> int:
    from ..fileio import check_output_file
    from ..model.importers import load_model

    if Path(args.output).suffix.lower() not in (".ply", ".obj"):
        raise ConfigError(f"{args.output}: export .ply or .obj")
    check_output_file(args.output, args.overwrite)
    model = load_model(args.model)
    code = model.layout().check_plausible(code_for(model, args))
    V = model.shape(code.alpha, code.delta)
    model.export_mesh(args.output, V, model.albedo(code.beta))
    print(f"wrote {args.output}")
    return 0


def cmd_model_correspondence(args) -> int:
    from ..detect import detector
    from ..detect.correspondence import user_file
    from ..detect.measure import build_correspondence
    from ..fileio import atomic_write_text, check_output_file
    from ..fitting.dense import calibrate_noise
    from ..model.importers import load_model
    from ..resources import envmap_files
    from .common import progress_printer

    if args.views < 3 or args.size < 64 or args.spp < 1:
        raise ConfigError("--views must be at least 3, --size at least 64, --spp at least 1")
    det = detector(args.detector)
    if not getattr(det, "dense", False):
        raise ConfigError(f"the {args.detector} detector has no dense points; use mediapipe")
    model = load_model(args.model)
    head = None
    if args.head == "whole":
        from ..data.head import whole_head

        head = whole_head(args.model, model)
    out = args.output or user_file(det.name, model)
    out.parent.mkdir(parents=True, exist_ok=True)
    check_output_file(out, args.overwrite)
    progress = progress_printer(args.json)
    corr, views = build_correspondence(model, det, args.views, args.size, args.spp,
                                       envmap_files(), progress=progress, head=head)
    scale, _ = calibrate_noise(model, corr, views, progress)
    corr = dataclasses.replace(corr, noise_scale=scale)
    atomic_write_text(out, corr.to_json())
    report = {"output": str(out), "detector": det.name, "topology": corr.topology,
              "views": corr.views, "points": len(corr.vertices), "kept": int(corr.used.sum()),
              "median_spread_mm": float(np.nanmedian(corr.spread_mm[corr.used])),
              "sigma_share": corr.sigma_share, "noise_scale": corr.noise_scale}
    if args.json:
        print_json(report)
    else:
        print(f"wrote {out}: {report['kept']} of {report['points']} points kept, median "
              f"spread {report['median_spread_mm']:.2f} mm over {corr.views} views; noise "
              f"{report['sigma_share']:.4f} of the box size (x{corr.noise_scale:g} "
              "calibrated)")
    return 0
