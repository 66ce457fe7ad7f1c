"""The thesis' synthetic MoFA experiment (Fig. 4.15) at this machine's scale.

    python benchmarks/mofa_synthetic.py [--model ict] [--train 800] [--val 100] [--steps 1500]
                                        [-o benchmarks/results/mofa]

Renders a training and a held-out corpus (path traced, `mi-face corpus`; `--renderer raster`:
mi_face's own image formation, as in the thesis' experiment), trains the encoder
self-supervised (photometric + regulariser at the thesis weights; `--landmarks` adds the
surrogate landmark loss) and evaluates the held-out set before training (the zero-initialised
encoder predicts the mean face: the do-nothing baseline) and after, and after on as many
training images (the gap between the two is the overfitting). Every stage resumes after an
interruption, and a larger `--train` grows the training corpus already rendered (its images
are kept). Writes mofa_<model>_<run>.json and prints a table next to the thesis' 21.6 -> 4.5 mm,
0.33 -> 0.05, 31.6 -> 3.9 px.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> int:
    from mi_face.data.corpus import RENDERERS, Corpus, generate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="ict")
    ap.add_argument("--train", type=int, default=800)
    ap.add_argument("--val", type=int, default=100)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--size", type=int, default=240)
    ap.add_argument("--spp", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--encoder", default="resnet18")
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("--grid", type=int, default=4,
                    help="cells of the encoder's last pooling (1: global average)")
    ap.add_argument("--input-size", type=int, default=120,
                    help="the encoder's input size (0: the corpus size)")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--lr-schedule", default="constant", choices=("constant", "cosine"))
    ap.add_argument("--mirror", action="store_true",
                    help="mirror a random half of each batch (augmentation)")
    ap.add_argument("--shift", type=int, default=0,
                    help="shift each image by up to this many pixels (augmentation)")
    ap.add_argument("--gain", type=float, default=0.0,
                    help="scale each image's channels by [1 - gain, 1 + gain] (augmentation)")
    ap.add_argument("--landmarks", action="store_true", help="add the surrogate landmark loss")
    ap.add_argument("--reg", type=float, default=2.9e-5, help="w_reg (thesis 2.9e-5)")
    ap.add_argument("--land", type=float, default=1.0,
                    help="w_land of the landmark surrogate (thesis: 1, a switch)")
    ap.add_argument("--photo", type=float, default=1.92,
                    help="w_photo of the photometric term (thesis 1.92)")
    ap.add_argument("--schedule", nargs=3, action="append", default=[],
                    metavar=("WEIGHT", "STEP", "VALUE"),
                    help="a staged loss: from STEP on, the weight (photo, land, reg, ...) is "
                         "VALUE (repeatable), e.g. --schedule photo 8000 0.15")
    ap.add_argument("--supervised-identity", type=float, default=0.0,
                    help="not MoFA: weight of a supervised term on the true identity "
                         "coefficients, the reference of what the encoder can learn")
    ap.add_argument("--part-lr", nargs=2, action="append", default=[],
                    metavar=("PART", "MULTIPLIER"),
                    help="a head part's learning-rate multiplier over the thesis' "
                         "(repeatable), e.g. --part-lr translation_z 1")
    ap.add_argument("--init", default="",
                    help="fine-tune: start from this checkpoint's encoder (fresh optimizer)")
    ap.add_argument("--renderer", default="path", choices=RENDERERS,
                    help="raster: corpora of mi_face's own image formation (the thesis' "
                         "synthetic experiment, no model error), in train_raster/, val_raster/")
    ap.add_argument("--also", type=Path, action="append", default=[],
                    help="another training corpus read with the rendered one (repeatable; "
                         "same model, size and field of view), e.g. one of other faces")
    ap.add_argument("--samples", type=int, default=2000,
                    help="vertices per image and step (thesis ch. 4.6); 0: all")
    ap.add_argument("--run", default="run", help="name of the training folder under -o")
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/mofa"))
    args = ap.parse_args()
    schedule = {}
    for name, step, value in args.schedule:
        try:
            schedule.setdefault(name, []).append([int(step), float(value)])
        except ValueError:
            ap.error(f"--schedule {name} {step} {value}: STEP must be an integer, VALUE a number")
    part_lr = {}
    for name, value in args.part_lr:
        try:
            part_lr[name] = float(value)
        except ValueError:
            ap.error(f"--part-lr {name} {value}: MULTIPLIER must be a number")

    from mi_face.fileio import atomic_write_text
    from mi_face.nets.evaluate import evaluate
    from mi_face.nets.train import TrainConfig, build, load_encoder, train

    out = args.output
    suffix = "" if args.renderer == "path" else f"_{args.renderer}"
    train_dir, val_dir = out / f"train{suffix}", out / f"val{suffix}"
    # The same seeds for either renderer: the same faces, poses and lights.
    generate(train_dir, args.train, args.model, args.size, args.spp, seed=1,
             workers=args.workers, renderer=args.renderer)
    generate(val_dir, args.val, args.model, args.size, args.spp, seed=2,
             workers=args.workers, renderer=args.renderer)
    data = [str(d) for d in [train_dir, *args.also]]
    cfg = TrainConfig(data=data if args.also else data[0], val_data=str(val_dir),
                      out=str(out / args.run), encoder=args.encoder, width=args.width,
                      grid=args.grid, input_size=args.input_size,
                      steps=args.steps, lr=args.lr, landmarks=args.landmarks,
                      lr_schedule=args.lr_schedule, mirror=args.mirror,
                      shift=args.shift, gain=args.gain, samples=args.samples,
                      weights={"reg": args.reg, "land": args.land, "photo": args.photo},
                      weight_schedule=schedule, supervised_identity=args.supervised_identity,
                      part_lr=part_lr,
                      init=args.init, checkpoint_every=100,
                      validate_every=max(100, args.steps // 4), val_images=32)
    _, model, camera, encoder, _ = build(cfg)
    before = evaluate(encoder, model, camera, Corpus(val_dir))
    train(cfg, resume=True)
    trained, _, _, _ = load_encoder(out / args.run / "checkpoint.pt")
    after = evaluate(trained, model, camera, Corpus(val_dir))
    # The same number of training images: the gap to the held-out set is the overfitting.
    seen = evaluate(trained, model, camera, Corpus(train_dir), args.val)
    result = {"model": model.name, "train_images": args.train, "val_images": args.val,
              "steps": args.steps, "size": args.size, "spp": args.spp,
              "renderer": args.renderer,
              "encoder": f"{args.encoder} width {args.width}",
              "grid": args.grid, "input_size": args.input_size, "landmarks": args.landmarks,
              "reg": args.reg, "land": args.land, "photo": args.photo,
              "weight_schedule": schedule, "supervised_identity": args.supervised_identity,
              "part_lr": part_lr, "init": args.init,
              "also": [str(d) for d in args.also],
              "lr": args.lr, "lr_schedule": args.lr_schedule, "mirror": args.mirror,
              "shift": args.shift, "gain": args.gain, "samples": args.samples,
              "before": before,
              "after": after,
              "after_training_images": seen,
              # From the step log, so that a resumed (or already finished) run reports the
              # time its steps took, not the time of the last call.
              "training_seconds": sum(json.loads(line)["seconds"] for line in
                                      (out / args.run / "log.jsonl").read_text().splitlines()),
              # The learning curve on the validation images, as training logged it.
              "validation": [json.loads(line) for line in
                             (out / args.run / "val.jsonl").read_text().splitlines()]}
    atomic_write_text(out.parent / f"mofa_{args.model}_{args.run}.json",
                      json.dumps(result, indent=1))
    print("\n| | geometric (mm) | photometric | landmarks (px) | inference |")
    print("|---|---|---|---|---|")
    for name, r in (("before training (mean face)", before), ("after training", after),
                    (f"after training, on {args.val} training images", seen)):
        print(f"| {name} | {r['geometric_mm']:.2f} | {r['photometric']:.3f} | "
              f"{r['landmark_px']:.1f} | {r['inference_ms']:.1f} ms |")
    print("| thesis (Fig. 4.15) | 21.6 -> 4.5 | 0.33 -> 0.05 | 31.6 -> 3.9 | |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
