"""MoFA on real faces: the committed encoder fine-tuned on real photos, on synthetic renders,
and on both, the same number of steps each, measured on real and synthetic held-out faces.

    python benchmarks/mofa_real.py [--steps 2000] [--synthetic 192] [--val 32]
                                   [--work benchmarks/results/mofa_real]

1. Corpora (each resumable, kept in --work): the 730 300-W photos of `../shared/data/real/
   faces300w/` with their own 68-point markup (`mi-face corpus --photos`; 300-W is for
   research use only), a path-traced ICT corpus of --synthetic faces (seed 5) and a held-out
   one of --val faces (seed 7). AFLW2000-3D and the videos and photo sets of `bench real` are
   not trained on: they are the real measure.
2. Runs, each from `benchmarks/results/mofa_ict_encoder_run_xz128k.pt` with its training
   settings (photometric + landmark + prior, mirror, shift, gain, cosine rate) for --steps
   steps: `real` (the 300-W corpus), `synthetic` (the rendered one), `mixed` (both, each batch
   item from either with probability 1/2: `data_weights`).
3. Each run's encoder and the committed one: the synthetic held-out corpus (`mi-face eval`:
   geometric error, share of the mean face's error removed, landmark px, inference ms) and
   `mi-face bench real --init` (AFLW2000-3D 2D and 3D landmark NME of the encoder alone and as
   the landmark stage's start, identity within/between and rank-1 over the videos and photo
   sets).
Writes results/mofa_real.json; docs/tables.py's `mofa_real` table reads it (docs/mofa.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMITTED = ROOT / "benchmarks" / "results" / "mofa_ict_encoder_run_xz128k.pt"
# run_xz128k's training settings (docs/mofa.md), the fine-tunes' too
SETTINGS = {"encoder": "resnet18", "width": 32, "grid": 4, "input_size": 120, "batch_size": 5,
            "lr": 1e-4, "lr_schedule": "cosine", "part_lr": {"translation_z": 1.0},
            "mirror": True, "shift": 8, "gain": 0.15, "samples": 2000, "landmarks": True,
            "weights": {"reg": 0.001, "land": 10.0, "photo": 0.15}, "checkpoint_every": 100}


def corpora(work: Path, n_synthetic: int, n_val: int) -> dict:
    from mi_face.bench.real import real_data_dir
    from mi_face.data.corpus import generate
    from mi_face.data.photo_corpus import build
    from mi_face.detect import detector

    out = {"real": work / "real_300w", "synthetic": work / "synthetic",
           "val": work / "synthetic_val"}
    build([real_data_dir() / "faces300w"], out["real"], "ict", detector("dlib"),
          progress=lambda m: None)
    generate(out["synthetic"], n_synthetic, "ict", seed=5, workers=2, progress=lambda m: None)
    generate(out["val"], n_val, "ict", seed=7, progress=lambda m: None)
    return out


def train_run(work: Path, name: str, data, steps: int, weights=None) -> Path:
    from mi_face.nets.train import TrainConfig, train

    cfg = TrainConfig(data=[str(d) for d in data], out=str(work / f"run_{name}"), steps=steps,
                      init=str(COMMITTED), validate_every=10 ** 9,
                      data_weights=list(weights or []), **SETTINGS)
    ckpt = work / f"run_{name}" / "checkpoint.pt"
    done = ckpt.is_file() and __import__("torch").load(
        ckpt, weights_only=False, map_location="cpu")["step"] >= steps
    if not done:
        train(cfg, resume=ckpt.is_file(), progress=lambda m: None)
    return ckpt


def measure(checkpoint: Path, val: Path) -> dict:
    from mi_face.bench.real import run
    from mi_face.data.corpus import Corpus
    from mi_face.fitting import FitSettings
    from mi_face.model.importers import load_model
    from mi_face.nets.evaluate import evaluate
    from mi_face.nets.train import corpus_model, load_encoder

    encoder, model, camera, cfg = load_encoder(checkpoint)
    corpus = Corpus(val)
    synthetic = evaluate(encoder, model, camera, corpus, truth_model=corpus_model(
        cfg, corpus.manifest))
    real = run(load_model("ict"), FitSettings(stages=("landmarks",)), quick=False,
               studies=("aflw2000", "identity"), progress=lambda m: None, init=checkpoint)
    aflw = real["aflw2000"]["summary"]
    ident = real["identity"]["summary"]
    return {"synthetic": synthetic,
            "aflw2000": {s: {"nme_2d": aflw[s].get("nme_2d"), "nme_3d": aflw[s]["nme_3d"]}
                         for s in aflw},
            "identity": {s: {k: ident[s][k] for k in ("within_mm", "between_mm", "ratio",
                                                        "rank1")} for s in ident}}


def table(result: dict) -> str:
    lines = ["| encoder | synthetic held-out: error (mm), removed | AFLW2000-3D encoder alone: "
             "2D / 3D NME | + landmark stage: 3D NME | identity (encoder alone): within / "
             "between, rank-1 | inference (ms) |", "|---|---|---|---|---|---|"]
    for name, r in result["runs"].items():
        s, a, i = r["synthetic"], r["aflw2000"], r["identity"]["init"]
        removed = 1 - s["geometric_mm"] / s["baseline_mm"]
        lines.append(
            f"| {name} | {s['geometric_mm']:.2f}, {100 * removed:.0f} % | "
            f"{100 * a['init']['nme_2d']:.2f} / {100 * a['init']['nme_3d']:.2f} % | "
            f"{100 * a['landmarks']['nme_3d']:.2f} % | {i['within_mm']:.2f} / "
            f"{i['between_mm']:.2f} mm, {100 * i['rank1']:.0f} % | "
            f"{s['inference_ms']:.1f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--synthetic", type=int, default=192)
    ap.add_argument("--val", type=int, default=32)
    ap.add_argument("--work", type=Path, default=ROOT / "benchmarks" / "results" / "mofa_real")
    ap.add_argument("--output", type=Path, default=ROOT / "benchmarks" / "results" /
                    "mofa_real.json")
    args = ap.parse_args()

    data = corpora(args.work, args.synthetic, args.val)
    runs = {"committed (synthetic, 32000 steps)": COMMITTED}
    t0 = time.perf_counter()
    seconds = {}
    for name, parts, weights in (("real", [data["real"]], None),
                                 ("synthetic", [data["synthetic"]], None),
                                 ("mixed", [data["real"], data["synthetic"]], [1, 1])):
        t = time.perf_counter()
        runs[f"{name} (+{args.steps} steps)"] = train_run(args.work, name, parts, args.steps,
                                                          weights)
        seconds[name] = time.perf_counter() - t
        print(f"trained {name} in {seconds[name]:.0f} s", flush=True)
    result = {"steps": args.steps, "synthetic_images": args.synthetic, "val_images": args.val,
              "train_seconds": seconds, "runs": {}}
    for name, ckpt in runs.items():
        result["runs"][name] = measure(ckpt, data["val"])
        print(f"measured {name}", flush=True)
    result["seconds"] = time.perf_counter() - t0
    args.output.write_text(json.dumps(result, indent=1, default=float))
    print(table(result))
    print(f"wrote {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
