"""`mi-face demo`: the main job on the built-in defaults."""

from __future__ import annotations


def register(sub) -> None:
    dm = sub.add_parser("demo", help="render and export the built-in face model")
    dm.add_argument("-o", "--output", default="demo_out")
    dm.add_argument("--size", type=int, default=256)
    dm.add_argument("--spp", type=int, default=64)
    dm.add_argument("--samples", type=int, default=3)
    dm.add_argument("--seed", type=int, default=0)
    dm.set_defaults(func=cmd_demo)


def cmd_demo(args) -> int:
    from ..demo import run

    run(args.output, size=args.size, spp=args.spp, n_samples=args.samples, seed=args.seed)
    return 0
