"""Can learned correctives (thesis ch. 5) recover shape a deficient base model lacks?

    python benchmarks/correctives.py [--train 1000] [--val 80] [--steps 3000]
                                     [--identity-modes 10] [--visibility] [--foreshortening]
                                     [--tag NAME]
                                     [--corrective-lr JSON]
                                     [-o benchmarks/results/mofa]

The corpus is rendered from the full ICT model (100 identity modes, mi_face's albedo model)
by mi_face's own image formation (`--renderer raster`: the thesis' synthetic setting, no model
error), 240 px. The deficient base is ICT with its first `--identity-modes` identity modes; its
pre-trained encoder (ch. 5.5.3's first phase) is the committed MoFA encoder restricted to those
modes. From there, at equal steps and the same loss weights (the thesis' fine-tuning weights,
with the committed encoder's landmark weight and augmentation), three runs fine-tune:

- `base`: the deficient base alone (MoFA);
- `multilevel`: the deficient base + geometry and reflectance correctives (ch. 5), reported at
  its base level and at its final level;
- `multilevel_free`: the same without the reflectance priors (sparsity and skin constancy),
  which pull the final albedo towards one skin colour where this corpus' faces have more;
- `full`: the full model (the reference the correctives aim at).

All are evaluated on the held-out images next to the mean face and the committed full-model
encoder without fine-tuning. Every run resumes after an interruption. `--visibility` trains
with camera visibility (`TrainConfig.visibility`), `--foreshortening` with each lane's
photometric residual weighed by its view cosine (`TrainConfig.foreshortening`). Writes
`benchmarks/results/correctives_ict<TAG>.json` and `correctives_ict<TAG>_modes_<run>.png` (the
learned modes of each multi-level run); the runs go to `<output>/correctives<TAG>/`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ENCODER = Path(__file__).resolve().parent / "results" / "mofa_ict_encoder_run_xz128k.pt"
TRAIN = 1000  # training images of `mofa_synthetic.py`'s raster corpus


def run_config(args, out: Path, name: str, data: Path, val: Path):
    from mi_face.nets.train import TrainConfig

    multilevel = {"identity_modes": args.identity_modes, "network": "multilevel",
                  "geometry_correctives": args.correctives,
                  "reflectance_correctives": args.correctives,
                  "corrective_lr": args.corrective_lr}
    kind = {"base": {"identity_modes": args.identity_modes},
            "multilevel": multilevel,
            "multilevel_free": {**multilevel,
                                "corrective_weights": {"sparsity": 0.0, "constancy": 0.0}},
            "full": {}}[name]
    return TrainConfig(data=str(data), val_data=str(val), out=str(out / name), **kind,
                       init=str(ENCODER), width=32, grid=4, input_size=120, batch_size=5,
                       steps=args.steps, lr=args.lr, lr_schedule="cosine", landmarks=True,
                       mirror=True, shift=8, gain=0.15, samples=2000,
                       part_lr={"translation_z": 1.0},
                       weights={"land": 10.0, "photo": 0.2, "reg": 0.003, "beta": 0.002},
                       checkpoint_every=250, validate_every=max(250, args.steps // 4),
                       val_images=args.val, visibility=args.visibility,
                       foreshortening=args.foreshortening)


def untrained(cfg):
    """The network a run starts from (its `init`, restricted to its model), in eval mode."""
    from mi_face.data.corpus import Corpus
    from mi_face.nets.train import _networks, init_from, load_checkpoint

    model, camera, net = _networks(cfg, Corpus(cfg.data).manifest)
    init_from(net, load_checkpoint(cfg.init), cfg.init)
    return net.eval(), model, camera


def modes_figure(net, model, codes, path: Path) -> None:
    """The learned geometry modes that vary most over the held-out images: each mode's
    displacement along the normal (mm, scaled by its coefficient's spread) on the mean face,
    and the reflectance modes' change of brightness."""
    import matplotlib
    from _figures import save_png

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np


    V, n = model.mean_shape, model.vertex_normals()
    rows = []
    for kind, theta, coeff in (("geometry", net.correctives.geometry, codes["geometry"]),
                               ("reflectance", net.correctives.reflectance,
                                codes["reflectance"])):
        spread = coeff.std(0)
        top = np.argsort(-spread)[:4]
        theta = theta.detach().numpy()
        rows.append([(kind, k, spread[k] * ((theta[k] * n).sum(1) if kind == "geometry"
                                           else theta[k].mean(1))) for k in top])
    fig, axes = plt.subplots(2, 4, figsize=(12, 6.4), dpi=90)
    face = model.face_mask
    for r, row in enumerate(rows):
        for c, (kind, k, field) in enumerate(row):
            ax = axes[r, c]
            lim = max(float(np.abs(field[face]).max()), 1e-6)
            sc = ax.scatter(V[face, 0], V[face, 1], c=field[face], s=1.5, cmap="coolwarm",
                            vmin=-lim, vmax=lim)
            ax.set_aspect("equal")
            ax.axis("off")
            ax.set_title(f"{kind} mode {k}")
            fig.colorbar(sc, ax=ax, fraction=0.046, label="mm along the normal"
                         if kind == "geometry" else "reflectance")
    fig.tight_layout()
    save_png(fig, path)


def table(result: dict) -> str:
    """The held-out errors of each network (docs/mofa.md reads this too)."""
    mean = result["mean_face_mm"]
    lines = ["| network | geometric (mm) | removed vs mean face | final level (mm) | "
             "inner face (base / final, mm) | identity (mm) | expression (mm) | "
             "photometric (base / final) | photometric on training images | landmarks (px) | "
             "correctives (mm) | training |", "|" + "---|" * 12]
    for name, r in result["rows"].items():
        run = result["runs"].get(name.split(",")[0], {})
        final = r.get("geometric_final_mm")
        def photo(e):
            return f"{e['photometric']:.3f}" + (f" / {e['photometric_final']:.3f}"
                                                if "photometric_final" in e else "")
        seen = photo(r["training_images"]) if "training_images" in r else "-"
        lines.append(" | ".join([
            f"| {name}", f"{r['geometric_mm']:.3f}",
            f"{100 * (1 - r['geometric_mm'] / mean):.0f} %",
            f"{final:.3f}" if final is not None else "-",
            f"{r['geometric_inner_mm']:.3f}" + (f" / {r['geometric_final_inner_mm']:.3f}"
                                                if final is not None else ""),
            f"{r['identity_mm']:.3f}",
            f"{r['expression_mm']:.3f}", photo(r), seen, f"{r['landmark_px']:.2f}",
            f"{r['corrective_mm']:.2f}" if final is not None else "-",
            f"{result['steps']} steps, {run['training_seconds'] / 60:.0f} min |"
            if run else "- |"]))
    lines.append(f"\nMean face on these {result['val_images']} held-out images: {mean:.2f} mm; "
                 f"{result['train_images']} training images.")
    return "\n".join(lines)


def main() -> int:
    import torch

    from mi_face.data.corpus import Corpus, generate
    from mi_face.fileio import atomic_write_text
    from mi_face.model.importers import load_model
    from mi_face.nets.evaluate import evaluate
    from mi_face.nets.train import load_encoder, train

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--train", type=int, default=TRAIN)
    ap.add_argument("--val", type=int, default=80)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--identity-modes", type=int, default=10)
    ap.add_argument("--correctives", type=int, default=64, help="C of each corrective basis")
    ap.add_argument("--runs", nargs="+", default=["base", "multilevel", "multilevel_free",
                                                  "full"],
                    choices=("base", "multilevel", "multilevel_free", "full"))
    ap.add_argument("--visibility", action="store_true",
                    help="mask the lanes the camera cannot see (TrainConfig.visibility)")
    ap.add_argument("--foreshortening", action="store_true",
                    help="weigh each lane's photometric residual by its view cosine "
                    "(TrainConfig.foreshortening)")
    ap.add_argument("--corrective-lr", type=json.loads, default={},
                    help="the correctives' rate multipliers over --lr (multilevel.CORRECTIVE_LR, "
                    "the thesis' 5x and 10x), as JSON, e.g. '{\"geometry\": 1, "
                    "\"reflectance\": 1}'")
    ap.add_argument("--tag", default="", help="a name for this run: its folder and "
                    "correctives_ict<TAG>.json (e.g. _s1000 beside the default)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/mofa"))
    args = ap.parse_args()

    out = args.output / f"correctives{args.tag}"
    # The folders and seeds of `mofa_synthetic.py --renderer raster`: the same faces (another
    # --train size renders its own folder).
    data = args.output / ("train_raster" if args.train == TRAIN else f"train_raster{args.train}")
    val = args.output / "val_raster"
    generate(data, args.train, "ict", 240, 64, seed=1, workers=args.workers, renderer="raster")
    generate(val, args.val, "ict", 240, 64, seed=2, workers=args.workers, renderer="raster")
    truth = load_model("ict")
    val_corpus = Corpus(val)

    def score(net, model, camera):
        return evaluate(net, model, camera, val_corpus, truth_model=truth)

    rows = {"full-model encoder (committed)": score(*untrained(run_config(
        args, out, "full", data, val)))}
    rows["deficient base (committed encoder, first modes)"] = score(*untrained(run_config(
        args, out, "base", data, val)))
    curves = {}
    for name in args.runs:
        cfg = run_config(args, out, name, data, val)
        train(cfg, resume=True)
        net, model, camera, _ = load_encoder(out / name / "checkpoint.pt")
        rows[f"{name}, fine-tuned"] = score(net, model, camera)
        # As many training images: does a level fit worse where it was trained, too?
        rows[f"{name}, fine-tuned"]["training_images"] = evaluate(
            net, model, camera, Corpus(data), args.val, truth_model=truth)
        log = (out / name / "log.jsonl").read_text().splitlines()
        curves[name] = {"training_seconds": sum(json.loads(x)["seconds"] for x in log),
                        "validation": [json.loads(x) for x in
                                       (out / name / "val.jsonl").read_text().splitlines()]}
        if name.startswith("multilevel"):
            with torch.no_grad():
                b = val_corpus.get(list(range(len(val_corpus))))
                code = net(torch.from_numpy(b["images"]).permute(0, 3, 1, 2).contiguous())
            modes_figure(net, model, {"geometry": code.geometry.numpy(),
                                      "reflectance": code.reflectance.numpy()},
                         Path(f"benchmarks/results/correctives_ict{args.tag}_modes_{name}.png"))
    mean_face = next(iter(rows.values()))["baseline_mm"]
    result = {"model": "ict", "renderer": "raster", "train_images": args.train,
              "val_images": args.val, "steps": args.steps, "lr": args.lr,
              "identity_modes": args.identity_modes, "correctives": args.correctives,
              "visibility": args.visibility,
              "foreshortening": args.foreshortening, "corrective_lr": args.corrective_lr,
              "mean_face_mm": mean_face, "rows": rows, "runs": curves}
    atomic_write_text(Path(f"benchmarks/results/correctives_ict{args.tag}.json"),
                      json.dumps(result, indent=1))
    print(table(result))
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
