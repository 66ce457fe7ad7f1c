"""How much training signal the MoFA losses give an encoder from scratch (a diagnostic).

    python benchmarks/mofa_signal.py [--corpus benchmarks/results/mofa/train]
                                     [--val benchmarks/results/mofa/val] [--steps 300]

Short runs of freshly initialised encoders (ResNet-18-like, width 32, Adam 3e-4, batch 5) on a
synthetic corpus, each scored by the surrogate landmark loss (eq. 4.9) of its predicted pose on
the mean shape, on 40 held-out images before and after training, and on its training batches:
(1) trained on that landmark loss with the last feature map averaged globally (grid 1, 240 px
input), (2) the same with a 4 x 4 grid of cells, (3) the grid at 120 px input (the default),
(4) the default encoder trained to regress the true pose directly (a supervised loss on
rotation and translation; MoFA does not have this, it is the reference for how fast the encoder
can learn pose at all), (5) the landmark loss on one fixed batch (can it fit five images?).
Prints a table and writes results/mofa_signal.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

# Supervised pose loss: squared errors in units of about 6 degrees, 5 mm (x, y) and 20 mm (z).
POSE_SCALE = [10.0, 10.0, 10.0, 0.2, 0.2, 0.05]
RUNS = (("landmark loss", "grid 1, 240 px", {"grid": 1, "input_size": 0}),
        ("landmark loss", "grid 4, 240 px", {"grid": 4, "input_size": 0}),
        ("landmark loss", "grid 4, 120 px", {}),
        ("supervised pose", "grid 4, 120 px", {}),
        ("one batch", "grid 4, 120 px", {}))


def run(corpus_dir: str, val, mode: str, encoder_settings: dict, steps: int) -> dict:
    import torch

    from mi_face.nets.train import TrainConfig, batch_indices, build, make_optimizer

    cfg = TrainConfig(data=corpus_dir, lr=3e-4, landmarks=True,
                      weights={"photo": 0.0, "reg": 0.0}, **encoder_settings)
    corpus, model, _, encoder, decoder = build(cfg)
    optimizer = make_optimizer(cfg, encoder)
    s = model.layout().slices()
    pose = np.r_[s["rotation"], s["translation"]]
    shape = slice(s["alpha"].start, s["delta"].stop)
    scale = torch.tensor(POSE_SCALE)

    def pose_landmark_loss(b, codes):
        """The landmark loss of the predicted pose on the mean shape."""
        probe = codes.detach().clone()
        probe[:, shape] = 0.0
        with torch.no_grad():
            return float(decoder(probe, torch.from_numpy(b["images"]),
                                 torch.from_numpy(b["landmarks"]),
                                 torch.from_numpy(b["confidence"])).mean())

    def held_out():
        encoder.eval()
        with torch.no_grad():
            codes = encoder(torch.from_numpy(val["images"]).permute(0, 3, 1, 2).contiguous())
        encoder.train()
        return pose_landmark_loss(val, codes)

    before, train_loss = held_out(), []
    for step in range(steps):
        b = corpus.get(list(range(cfg.batch_size)) if mode == "one batch"
                       else batch_indices(cfg, step, len(corpus)))
        images = torch.from_numpy(b["images"])
        lm = (torch.from_numpy(b["landmarks"]), torch.from_numpy(b["confidence"]))
        codes = encoder(images.permute(0, 3, 1, 2).contiguous())
        if mode == "supervised pose":
            truth = torch.from_numpy(b["codes"][:, pose]).float()
            loss = (((codes[:, pose] - truth) * scale) ** 2).mean()
            train_loss.append(pose_landmark_loss(b, codes))
        else:
            loss = decoder(codes, images, *lm).mean()
            train_loss.append(float(loss.detach()))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return {"steps": steps, "held_out_before": before, "held_out_after": held_out(),
            "train": train_loss}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", default="benchmarks/results/mofa/train")
    ap.add_argument("--val", default="benchmarks/results/mofa/val")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("-o", "--output", type=Path,
                    default=Path("benchmarks/results/mofa_signal.json"))
    args = ap.parse_args()

    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.nets.threads import configure

    configure()
    val = Corpus(args.val).get(list(range(40)))
    rows = []
    for mode, encoder, settings in RUNS:
        r = run(args.corpus, val, mode, settings, 50 if mode == "one batch" else args.steps)
        rows.append({"trained on": mode, "encoder": encoder, **r})
        print(f"  {mode}, {encoder}: held out {r['held_out_before']:.4f} -> "
              f"{r['held_out_after']:.4f}", flush=True)
    atomic_write_text(args.output, json.dumps(rows, indent=1))
    print("\n| trained on | encoder | steps | held-out landmark loss, before -> after "
          "| training batches, first 30 -> last 30 steps |")
    print("|---|---|---|---|---|")
    for r in rows:
        L = r["train"]
        print(f"| {r['trained on']} | {r['encoder']} | {r['steps']} | "
              f"{r['held_out_before']:.4f} -> {r['held_out_after']:.4f} | "
              f"{np.mean(L[:30]):.4f} -> {np.mean(L[-30:]):.4f} |")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
