"""`mi-face train|eval|export-encoder`: MoFA training and evaluation."""

from __future__ import annotations

from .common import print_metrics


def register(sub) -> None:
    t = sub.add_parser("train", help="self-supervised MoFA or multi-level model training "
                       "from a config")
    t.add_argument("--config", required=True, help="TOML (or YAML) file, see docs/mofa.md")
    t.add_argument("--resume", action="store_true", help="continue from the checkpoint")
    t.add_argument("--overwrite", action="store_true", help="start over in a folder that holds "
                   "a run")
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


def cmd_train(args) -> int:
    import dataclasses

    from ..nets.train import TrainConfig, train

    cfg = TrainConfig.load(args.config)
    overrides = {k: v for k, v in (("steps", args.steps), ("out", args.output)) if v}
    cfg = dataclasses.replace(cfg, **overrides)
    summary = train(cfg, resume=args.resume, overwrite=args.overwrite)
    print(f"trained {summary['steps']} steps in {summary['seconds']:.1f} s; "
          f"checkpoint {summary['checkpoint']}")
    return 0


def cmd_eval(args) -> int:
    from ..data.corpus import Corpus
    from ..nets.evaluate import evaluate
    from ..nets.train import corpus_model, load_encoder

    encoder, model, camera, cfg = load_encoder(args.checkpoint)
    corpus = Corpus(args.data)
    res = evaluate(encoder, model, camera, corpus, args.images,
                   truth_model=corpus_model(cfg, corpus.manifest))
    print_metrics(res, args.json)
    return 0


def cmd_export_encoder(args) -> int:
    from ..nets.train import export_encoder

    out = export_encoder(args.checkpoint, args.output)
    print(f"encoder of {args.checkpoint} -> {out} ({out.stat().st_size / 1e6:.1f} MB)")
    return 0
