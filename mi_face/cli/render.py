"""`mi-face render`: an image of a model + code with any of the three integrators."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from .common import code_for


def register(sub) -> None:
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
    r.add_argument("--overwrite", action="store_true", help="replace existing output files")
    r.set_defaults(func=cmd_render)


def cmd_render(args) -> int:
    from ..camera import Camera
    from ..data.images import auto_expose, write_image
    from ..fileio import check_output_file
    from ..integrators.render import check_renderable, render_image
    from ..model.importers import load_model

    if args.spp < 1 or args.max_depth < 1 or args.size < 8:
        raise ConfigError("--spp and --max-depth must be at least 1, --size at least 8")
    out = Path(args.output)
    if out.suffix and out.suffix.lower() not in (".exr", ".png"):
        raise ConfigError(f"{out}: write .exr or .png, or give a name without a suffix for both")
    targets = [out] if out.suffix else [out.with_suffix(".exr"), out.with_suffix(".png")]
    for t in targets:  # before the work, not after it
        check_output_file(t, args.overwrite)
    model = load_model(args.model)
    camera = Camera.from_fov(args.size, args.size, fov_y_deg=args.fov)
    code = check_renderable(model, code_for(model, args), camera)
    env = None
    if args.envmap:
        from ..integrators import path

        env = path.Environment.from_file(args.envmap, scale=args.envmap_scale)
    img = render_image(model, code, camera, args.integrator, env, spp=args.spp,
                       max_depth=args.max_depth, seed=args.seed)
    for t in targets:
        write_image(t, auto_expose(img) if t.suffix.lower() == ".png" and args.expose else img)
    print("wrote " + ", ".join(map(str, targets)))
    return 0
