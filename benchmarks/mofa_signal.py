"""How much training signal the MoFA losses give an encoder from scratch (a diagnostic).

    python benchmarks/mofa_signal.py [--corpus benchmarks/results/mofa/train] [--steps 300]

Three short runs of the same freshly initialised encoder (ResNet-18-like, width 32, Adam 3e-4,
batch 5) on a synthetic corpus, each logging the surrogate landmark loss of its predictions
(eq. 4.9, pose and the mean shape) per step: (1) trained on that landmark loss alone,
(2) trained to regress the true pose directly (a supervised loss on rotation and translation;
MoFA does not have this, it is the reference for how fast the encoder can learn pose at all),
(3) the landmark loss on one fixed batch (can it fit five images?). Prints the mean landmark
loss of the first and last 30 steps of each and writes results/mofa_signal.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

# Supervised pose loss: squared errors in units of about 6 degrees, 5 mm (x, y) and 20 mm (z).
POSE_SCALE = [10.0, 10.0, 10.0, 0.2, 0.2, 0.05]


def run(corpus_dir: str, mode: str, steps: int) -> list[float]:
    import torch

    from mi_face.nets.train import TrainConfig, _optimizer, batch_indices, build

    cfg = TrainConfig(data=corpus_dir, lr=3e-4, landmarks=True,
                      weights={"photo": 0.0, "reg": 0.0})
    corpus, model, _, encoder, decoder = build(cfg)
    optimizer = _optimizer(cfg, encoder)
    s = model.layout().slices()
    pose = np.r_[s["rotation"], s["translation"]]
    shape = slice(s["alpha"].start, s["delta"].stop)
    scale = torch.tensor(POSE_SCALE)
    landmark_loss = []
    for step in range(steps):
        b = corpus.get(list(range(cfg.batch_size)) if mode == "one batch"
                       else batch_indices(cfg, step, len(corpus)))
        images = torch.from_numpy(b["images"])
        lm = (torch.from_numpy(b["landmarks"]), torch.from_numpy(b["confidence"]))
        codes = encoder(images.permute(0, 3, 1, 2).contiguous())
        if mode == "supervised pose":
            truth = torch.from_numpy(b["codes"][:, pose]).float()
            loss = (((codes[:, pose] - truth) * scale) ** 2).mean()
            probe = codes.detach().clone()
            probe[:, shape] = 0.0
            with torch.no_grad():
                landmark_loss.append(float(decoder(probe, images, *lm).mean()))
        else:
            loss = decoder(codes, images, *lm).mean()
            landmark_loss.append(float(loss.detach()))
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return landmark_loss


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--corpus", default="benchmarks/results/mofa/train")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("-o", "--output", type=Path,
                    default=Path("benchmarks/results/mofa_signal.json"))
    args = ap.parse_args()

    from mi_face.fileio import atomic_write_text
    from mi_face.nets.threads import configure

    configure()
    runs = {}
    for mode, steps in (("landmark loss", args.steps), ("supervised pose", args.steps),
                        ("one batch", 50)):
        runs[mode] = run(args.corpus, mode, steps)
        print(f"  {mode}: {np.mean(runs[mode][:30]):.4f} -> {np.mean(runs[mode][-30:]):.4f}",
              flush=True)
    atomic_write_text(args.output, json.dumps(runs, indent=1))
    print("\n| trained on | steps | landmark loss, first 30 steps | last 30 steps |")
    print("|---|---|---|---|")
    for mode, L in runs.items():
        print(f"| {mode} | {len(L)} | {np.mean(L[:30]):.4f} | {np.mean(L[-30:]):.4f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
