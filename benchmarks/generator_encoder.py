"""The MoFA encoder fine-tuned on the face generator's own faces, as StyleRig's reader.

    python benchmarks/generator_encoder.py [--faces 1024] [--steps 2000]

The issue's suggestion when the encoder reads the generator poorly (its 68 points sit 3.3 %
of the face from dlib's on them, the landmark stage's 0.9 %, results/generator_reading.json):
`--faces` prior latents (seed 2; RigNet's corpus is seed 0, its held-out faces seed 1) drawn,
4x upsampled, written as PNGs, read by `mi-face corpus --photos` (dlib's HOG, framed and
cropped as every corpus), and the committed mixed encoder fine-tuned on them self-supervised for
`--steps` steps with its own settings (benchmarks/mofa_real.py's). Work folder
results/generator_encoder/ (gitignored: the corpus, the run); the encoder is exported to
results/mofa_ict_encoder_generator.pt. Then `benchmarks/generator_reading.py --encoders ...`
measures how it reads held-out generated faces.
"""

from __future__ import annotations

import argparse
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
MIXED = RESULTS / "mofa_ict_encoder_mixed_300w.pt"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--faces", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--detector", default="dlib-hog", help="dlib without its CNN check of "
                    "unsure faces (five times faster here; the generator draws no clutter)")
    ap.add_argument("--work", type=Path, default=RESULTS / "generator_encoder")
    ap.add_argument("--output", type=Path, default=RESULTS / "mofa_ict_encoder_generator.pt")
    args = ap.parse_args()

    from mofa_real import SETTINGS

    from mi_face.data.images import write_png
    from mi_face.data.photo_corpus import build
    from mi_face.detect import detector
    from mi_face.nets.generator import for_detection, latents, load_generator
    from mi_face.nets.train import TrainConfig, export_encoder, train

    faces = args.work / "faces"
    faces.mkdir(parents=True, exist_ok=True)
    net = load_generator()
    z = latents(args.faces, 2)
    for start in range(0, args.faces, 64):
        for k, image in enumerate(for_detection(net(z[start:start + 64]))):
            path = faces / f"face{start + k:05d}.png"
            if not path.is_file():
                write_png(path, image)
    corpus = args.work / f"corpus_{args.detector}"
    build([faces], corpus, "ict", detector(args.detector))
    cfg = TrainConfig(data=[str(corpus)], out=str(args.work / "run"), steps=args.steps,
                      init=str(MIXED), validate_every=10 ** 9, **SETTINGS)
    summary = train(cfg, resume=True)
    out = export_encoder(summary["checkpoint"], args.output)
    print(f"fine-tuned {args.steps} steps in {summary['seconds']:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
