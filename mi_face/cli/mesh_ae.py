"""`mi-face mesh-ae data|train|eval|sample|interpolate`: mesh autoencoders."""

from __future__ import annotations

import sys

from ..errors import ConfigError
from ..fileio import output_folder
from .common import print_json, print_metrics, progress_printer

# Bounds on what one command writes and holds: a sample is a mesh file (a 100000-sample
# request grew to 24 GB), a decimation beyond this leaves no mesh to learn.
MAX_SAMPLES = 1000
MAX_DECIMATION = 64.0


def register(sub) -> None:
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
    mad.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    mad.add_argument("-o", "--output", required=True, help="dataset .npz")
    mad.set_defaults(func=cmd_mesh_ae_data)
    mat = masub.add_parser("train", help="train one model from a config (resumable)")
    mat.add_argument("--config", required=True, help="TOML (or YAML) [mesh_ae] table")
    mat.add_argument("--resume", action="store_true")
    mat.add_argument("--overwrite", action="store_true", help="start over in a folder that "
                     "holds a run")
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
    mas.add_argument("--overwrite", action="store_true", help="replace existing outputs")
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
    mai.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    mai.add_argument("-o", "--output", required=True)
    mai.add_argument("--json", action="store_true")
    mai.set_defaults(func=cmd_mesh_ae_interpolate)


def cmd_mesh_ae_data(args) -> int:
    from ..fileio import check_output_file
    from ..model.importers import load_model
    from ..nets.mesh.data import generate

    def progress(i, n):
        if i == n or i % max(1, n // 10) == 0:
            print(f"  {i}/{n} identities", file=sys.stderr)

    import math

    if args.identities < 1 or args.intensities < 1:
        raise ConfigError("--identities and --intensities must be at least 1")
    if not (math.isfinite(args.identity_scale) and args.identity_scale > 0):
        raise ConfigError(f"--identity-scale must be a positive number, got "
                          f"{args.identity_scale}")
    if not (math.isfinite(args.decimation) and 1 <= args.decimation <= MAX_DECIMATION):
        raise ConfigError(f"--decimation must be 1..{MAX_DECIMATION:g} (the vertex count's "
                          f"reduction), got {args.decimation}")
    check_output_file(args.output, args.overwrite)  # before the work, not after it
    ds = generate(load_model(args.model), args.identities, args.intensities,
                  args.identity_scale, args.decimation, args.seed, progress,
                  args.prior_expressions)
    ds.save(args.output)
    print(f"{len(ds)} meshes of {ds.n_vertices} vertices, {len(ds.label_names)} expression "
          f"classes -> {args.output}")
    return 0


def cmd_mesh_ae_train(args) -> int:
    import dataclasses

    from ..nets.mesh.train import MeshAEConfig, train

    cfg = MeshAEConfig.load(args.config)
    overrides = {k: v for k, v in (("epochs", args.epochs), ("out", args.output)) if v}
    cfg = dataclasses.replace(cfg, **overrides)
    cfg.check()
    res = train(cfg, resume=args.resume, overwrite=args.overwrite,
                progress=progress_printer(args.json))
    if args.json:
        print_json(res)
    return 0


def cmd_mesh_ae_eval(args) -> int:
    from ..nets.mesh.train import evaluate

    res = evaluate(args.checkpoint, args.split)
    print_metrics(res, args.json)
    return 0


def cmd_mesh_ae_sample(args) -> int:
    from ..nets.mesh.outputs import write_samples

    if not 1 <= args.n <= MAX_SAMPLES:
        raise ConfigError(f"-n must be 1..{MAX_SAMPLES} (each sample is a mesh file), got "
                          f"{args.n}")
    with output_folder(args.output, args.overwrite) as out:
        res = write_samples(args.checkpoint, out, args.n, args.seed)
    print_json(res) if args.json else print(f"{res['meshes']} samples -> {args.output}")
    return 0


def cmd_mesh_ae_interpolate(args) -> int:
    from ..nets.mesh.outputs import write_interpolation

    if not 2 <= args.steps <= MAX_SAMPLES:
        raise ConfigError(f"--steps must be 2..{MAX_SAMPLES}, got {args.steps}")
    with output_folder(args.output, args.overwrite) as out:
        res = write_interpolation(args.checkpoint, out, args.source, args.target, args.steps,
                                  args.part)
    if args.json:
        print_json(res)
        return 0
    for r in res["parts"] or []:
        print(f"part {r['part']}: {100 * r['inside_share']:.0f} % of the change inside its "
              f"region ({100 * r['area_share']:.0f} % of the vertices)")
    print(f"sequences -> {args.output}")
    return 0
