"""`mi-face edit` and `mi-face rig train|eval`: StyleRig and PIE (docs/stylerig.md)."""

from __future__ import annotations

from pathlib import Path

from ..errors import ConfigError
from ..fileio import output_folder
from .common import print_json, progress_printer

DEFAULT_RIG = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / \
    "stylerig_rignet.pt"


def register(sub) -> None:
    e = sub.add_parser("edit", help="edit the pose, expression and light of generated faces "
                       "(--sample) or of a portrait (embedded by PIE) through a RigNet")
    e.add_argument("image", nargs="?", help="a portrait photo (PNG/JPEG/EXR) to embed and "
                   "edit; or --sample")
    e.add_argument("--sample", type=int, metavar="K", help="edit K faces of the generator's "
                   "prior instead")
    e.add_argument("--seed", type=int, default=0, help="--sample: the latents' seed")
    e.add_argument("--yaw", type=float, nargs="+", default=[], metavar="DEG",
                   help="one pose edit per value: the head turned to this yaw")
    e.add_argument("--pitch", type=float, nargs="+", default=[], metavar="DEG",
                   help="one pose edit per value: the head tilted to this pitch")
    e.add_argument("--expression", nargs="+", default=[], metavar="NAME=W",
                   help="one expression edit: the model's blendshapes set to these weights "
                   "(e.g. jawOpen=0.8 mouthSmile_L=0.6)")
    e.add_argument("--light", nargs="+", default=[], metavar="AZ,EL",
                   help="one light edit per value: the light turned to azimuth,elevation "
                   "degrees (0,0 from the camera; 60,0 from the face's left)")
    e.add_argument("--mix", choices=("pose", "expression", "light"), help="--sample: also "
                   "mixing.png, each row's component given to every column's face (Fig. 7.5)")
    e.add_argument("--rig", default=str(DEFAULT_RIG), help="a `mi-face rig train` checkpoint "
                   "(default: the committed one)")
    e.add_argument("--pie-steps", type=int, nargs=2, default=None, metavar=("Z", "EXTENDED"),
                   help="PIE's iterations in z, then in z and the residual (default 200 100)")
    e.add_argument("--face", type=int, default=0, help="with an image: the detected face "
                   "(0 = the largest)")
    e.add_argument("-o", "--output", required=True, help="output folder")
    e.add_argument("--overwrite", action="store_true", help="replace an output folder that "
                   "already holds files")
    e.add_argument("--json", action="store_true", help="print edits.json to stdout")
    e.set_defaults(func=cmd_edit)

    r = sub.add_parser("rig", help="train and measure RigNet (StyleRig, thesis ch. 7)")
    rsub = r.add_subparsers(dest="rig_command", required=True)
    rt = rsub.add_parser("train", help="train a RigNet through an encoder (resumable)")
    rt.add_argument("--encoder", required=True, help="the reader: a MoFA `mi-face train` "
                    "checkpoint")
    rt.add_argument("--steps", type=int, default=600)
    rt.add_argument("--corpus-size", type=int, default=512, help="prior latents drawn for "
                    "the corpus (those the detector finds are kept)")
    rt.add_argument("--batch-size", type=int, default=4)
    rt.add_argument("--lr", type=float, default=3e-3)
    rt.add_argument("--network", choices=("anchored", "linear"), default="anchored",
                    help="anchored (the identity at the source's reading) or the chapter's "
                    "linear RigNet")
    rt.add_argument("--keep", type=float, help="weight of the reader's change in what an "
                    "edit keeps (default 0.1; 0: the chapter's losses only)")
    rt.add_argument("-o", "--output", required=True, help="the run's folder")
    rt.add_argument("--resume", action="store_true", help="continue the run in the folder")
    rt.add_argument("--overwrite", action="store_true", help="start the folder's run over")
    rt.set_defaults(func=cmd_rig_train)
    rv = rsub.add_parser("eval", help="edit held-out latents and read them back (JSON)")
    rv.add_argument("checkpoint")
    rv.add_argument("--latents", type=int, default=96, help="held-out prior latents drawn")
    rv.add_argument("--seed", type=int, default=1, help="their seed (the corpus's is 0)")
    rv.set_defaults(func=cmd_rig_eval)


def parse_edits(args, model) -> list:
    from ..nets.rig_edits import Edit

    edits = [Edit.pose(yaw=y) for y in args.yaw] + [Edit.pose(pitch=p) for p in args.pitch]
    if args.expression:
        weights = {}
        for item in args.expression:
            name, eq, value = item.partition("=")
            try:
                weights[name] = float(value)
            except ValueError:
                raise ConfigError(f"--expression {item!r}: give NAME=WEIGHT") from None
            if not eq:
                raise ConfigError(f"--expression {item!r}: give NAME=WEIGHT")
        edits.append(Edit.expression(weights, model))
    for item in args.light:
        try:
            az, el = (float(v) for v in item.split(","))
        except ValueError:
            raise ConfigError(f"--light {item!r}: give AZIMUTH,ELEVATION in degrees") from None
        edits.append(Edit.light(az, el))
    return edits


def cmd_edit(args) -> int:
    from ..nets.generator import latents
    from ..nets.rig_edits import edit_latents, mix_latents, write_edits
    from ..nets.stylerig import load_rig

    if (args.image is None) == (args.sample is None):
        raise ConfigError("give a portrait IMAGE or --sample K, not both")
    if args.sample is not None and not 1 <= args.sample <= 64:
        raise ConfigError(f"--sample must be between 1 and 64, got {args.sample}")
    if args.mix and args.sample is None:
        raise ConfigError("--mix mixes generated faces: it needs --sample")
    if args.pie_steps and args.sample is not None:
        raise ConfigError("--pie-steps embeds a portrait: it needs an IMAGE")
    if not Path(args.rig).is_file():
        raise ConfigError(f"{args.rig}: no such RigNet checkpoint (train one with "
                          "`mi-face rig train`)")
    with output_folder(args.output, args.overwrite) as tmp:
        rig = load_rig(args.rig)
        edits = parse_edits(args, rig.reader.model)
        if not edits and not args.mix:
            raise ConfigError("no edit asked for: give --yaw, --pitch, --expression, --light "
                              "or --mix")
        if args.sample is not None:
            z = latents(args.sample, args.seed)
            result = edit_latents(rig, z, edits)
            mix = mix_latents(rig, z, args.mix) if args.mix else None
            write_edits(tmp, rig, result, mix=mix)
        else:
            from ..data.images import write_png
            from ..nets.generator import to_linear
            from ..nets.pie import embed_photo
            from ..nets.rig_edits import upsampled

            emb, target, history = embed_photo(rig, args.image, args.face, args.pie_steps,
                                               progress=progress_printer(args.json))
            result = edit_latents(rig, emb.z, edits, draw=lambda z: emb.images(rig, z))
            stem = Path(args.image).stem
            write_edits(tmp, rig, result, names=[stem])
            # the photo as the generator frames it: what the embedding reproduces
            write_png(tmp / f"{stem}_photo.png", upsampled(to_linear(target.generated)[0]))
            emb.save(tmp / "embedding.pt", history)
        report = (tmp / "edits.json").read_text()
    if args.json:
        print(report)
    else:
        print(f"{len(result.sources)} face(s), {len(edits)} edit(s) -> {args.output}/ "
              "(contact_sheet.png, edits.json)")
    return 0


def cmd_rig_train(args) -> int:
    from ..nets.stylerig import RigConfig, train_rignet

    given = {"keep": args.keep} if args.keep is not None else {}
    cfg = RigConfig(out=args.output, encoder=args.encoder, steps=args.steps,
                    corpus_size=args.corpus_size, batch_size=args.batch_size, lr=args.lr,
                    network=args.network, **given)
    summary = train_rignet(cfg, resume=args.resume, overwrite=args.overwrite)
    print(f"trained {summary['steps']} steps in {summary['seconds']:.1f} s on "
          f"{summary['corpus']} faces; checkpoint {summary['checkpoint']}")
    return 0


def cmd_rig_eval(args) -> int:
    from ..nets.rig_metrics import measure_rig
    from ..nets.stylerig import build_rig_corpus, load_rig

    if args.latents < 2:
        raise ConfigError(f"--latents must be at least 2, got {args.latents}")
    rig = load_rig(args.checkpoint)
    corpus = build_rig_corpus(rig.reader, args.latents, args.seed)
    report = measure_rig(rig, corpus, args.seed)
    print_json(report)
    return 0
