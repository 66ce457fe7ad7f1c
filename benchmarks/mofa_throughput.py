"""MoFA training throughput and where a step's time goes (data, encoder, decoder + loss), for
500 / 2000 / all sampled vertices (thesis Fig. 4.3) and two encoder settings.

    python benchmarks/mofa_throughput.py [--corpus benchmarks/results/mofa/train] [--repeats 20]

One training step of `mi-face train` split into its parts, measured side by side in one
process (medians of `--repeats` steps after a warm-up): reading the batch from the corpus
(held in memory, as in training once each shard has been read), the encoder's forward and
backward, the Dr.Jit decoder + loss's forward and backward through dr.wrap, Adam's update.
The encoder runs at its defaults (4 x 4 grid, 120 px input) and, at 2000 vertices, as it was
before them (global average, the corpus' 240 px). Writes results/mofa_throughput.json and
prints the table.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", type=Path, default=Path("benchmarks/results/mofa/train"))
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--batch", type=int, default=5)
    ap.add_argument("--width", type=int, default=32)
    ap.add_argument("-o", "--output", type=Path,
                    default=Path("benchmarks/results/mofa_throughput.json"))
    args = ap.parse_args()

    import torch

    from mi_face.fileio import atomic_write_text
    from mi_face.nets.threads import configure
    from mi_face.nets.train import TrainConfig, build, make_optimizer

    configure()
    rows = []
    settings = [(2000, 1, 0), (500, 4, 120), (2000, 4, 120), (0, 4, 120)]
    for samples, grid, input_size in settings:
        cfg = TrainConfig(data=str(args.corpus), batch_size=args.batch, width=args.width,
                          samples=samples, landmarks=True, grid=grid, input_size=input_size)
        corpus, model, _, encoder, decoder = build(cfg)
        optimizer = make_optimizer(cfg, encoder)
        corpus.preload()  # every shard into memory
        rng = np.random.default_rng(0)
        times = {"data": [], "encoder": [], "decoder": [], "optimizer": []}
        for it in range(args.repeats + 3):
            t0 = time.perf_counter()
            b = corpus.get(rng.choice(len(corpus), args.batch, replace=False))
            images = torch.from_numpy(b["images"])
            lm = (torch.from_numpy(b["landmarks"]), torch.from_numpy(b["confidence"]))
            t1 = time.perf_counter()
            codes = encoder(images.permute(0, 3, 1, 2).contiguous())
            t2 = time.perf_counter()
            leaf = codes.detach().requires_grad_()
            loss = decoder(leaf, images, *lm).mean()
            loss.backward()
            t3 = time.perf_counter()
            codes.backward(leaf.grad)
            t4 = time.perf_counter()
            optimizer.step()
            optimizer.zero_grad()
            t5 = time.perf_counter()
            if it >= 3:
                times["optimizer"].append(t5 - t4)
                times["data"].append(t1 - t0)
                times["decoder"].append(t3 - t2)
                times["encoder"].append((t2 - t1) + (t4 - t3))
        med = {k: float(np.median(v)) * 1e3 for k, v in times.items()}
        step = sum(med.values())
        n = len(decoder.sampler.candidates) if not samples else samples
        rows.append({"samples": samples or "all", "vertices": n, "grid": grid,
                     "input_px": input_size or corpus.manifest["size"],
                     **{f"{k}_ms": v for k, v in med.items()},
                     "step_ms": step, "images_per_s": args.batch / step * 1e3})
    result = {"model": model.name, "batch": args.batch, "encoder_width": args.width,
              "repeats": args.repeats, "rows": rows}
    atomic_write_text(args.output, json.dumps(result, indent=1))
    print(f"{model.name}, batch {args.batch}, ResNet-18-like encoder at width {args.width}")
    print("\n| vertices per image | encoder grid, input | data (ms) | encoder fwd+bwd (ms) "
          "| decoder + loss fwd+bwd (ms) | Adam (ms) | step (ms) | images / s |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['samples']} ({r['vertices']}) | {r['grid']}, {r['input_px']} px "
              f"| {r['data_ms']:.1f} | {r['encoder_ms']:.1f} "
              f"| {r['decoder_ms']:.1f} | {r['optimizer_ms']:.1f} | {r['step_ms']:.1f} "
              f"| {r['images_per_s']:.1f} |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
