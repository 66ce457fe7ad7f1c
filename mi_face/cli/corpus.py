"""`mi-face corpus`: render a synthetic training corpus."""

from __future__ import annotations


def register(sub) -> None:
    from ..data.corpus import RENDERERS

    c = sub.add_parser("corpus", help="render a synthetic training corpus, or (--photos) "
                       "build one of real faces (resumable)")
    c.add_argument("-o", "--output", required=True)
    c.add_argument("--photos", nargs="+", metavar="PATH", help="real faces instead of "
                   "rendered ones: images, folders (searched recursively) and videos; each "
                   "face detected (or read from NAME.pts beside its image), framed as the "
                   "synthetic faces are and cropped to --size (docs/mofa.md)")
    c.add_argument("--detector", default="dlib", help="with --photos: the face detector "
                   "(dlib: the most accurate 68 points; dlib-hog, mediapipe)")
    c.add_argument("--video-stride", type=int, default=10, help="with --photos: every N-th "
                   "frame of a video")
    c.add_argument("--images", type=int, default=256)
    c.add_argument("--model", default="builtin")
    c.add_argument("--size", type=int, default=240)
    c.add_argument("--spp", type=int, default=64)
    c.add_argument("--shard-size", type=int, default=32)
    c.add_argument("--workers", type=int, default=1, help="rendering processes")
    c.add_argument("--seed", type=int, default=0)
    c.add_argument("--frames", type=int, default=1, help="frames per person (multi-frame "
                   "data for FML): one identity and albedo, per-frame pose, expression, light "
                   "and background; --images counts frames")
    c.add_argument("--sh-only", action="store_true", help="random SH light only")
    c.add_argument("--renderer", default="path", choices=RENDERERS,
                   help="raster: mi_face's own SH-Lambertian image formation, no model error "
                        "(the thesis' synthetic experiment); path: Mitsuba path tracing")
    c.set_defaults(func=cmd_corpus)


def cmd_corpus(args) -> int:
    from ..data.corpus import generate

    if args.photos:
        from ..data.photo_corpus import build
        from ..detect import detector

        m = build(args.photos, args.output, args.model, detector(args.detector), args.size,
                  args.shard_size, args.video_stride)
        c = m["counts"]
        print(f"corpus of {m['images']} real faces from {len(m['sources'])} sources in "
              f"{args.output} ({c['no_face']} without a face, {c['unreadable']} unreadable, "
              f"{c['cut_off']} faces cut off)")
        return 0
    m = generate(args.output, args.images, args.model, args.size, args.spp, args.shard_size,
                 args.seed, args.workers, envmaps=not args.sh_only, renderer=args.renderer,
                 frames=args.frames)
    people = f" ({m['images'] // m['frames']} people)" if m["frames"] > 1 else ""
    print(f"corpus of {m['images']} images{people} in {args.output}")
    return 0
