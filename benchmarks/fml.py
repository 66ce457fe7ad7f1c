"""Can FML (thesis ch. 6) learn an identity model from scratch, and do more frames help?

    python benchmarks/fml.py [--people 200] [--val-people 20] [--frames 4] [--steps 2000]
                             [--validate-every N] [--weights JSON] [--fml-lr JSON]
                             [--visibility] [--foreshortening]
                             [--identity-features branch|towers] [--tag NAME]
                             [-o benchmarks/results/mofa]

A multi-frame corpus of the full ICT model (`mi-face corpus --frames 4 --renderer raster`:
mi_face's own image formation, 240 px; one identity and albedo per person, pose, expression,
light and background per frame) trains an FML network whose face model starts as the mean
face with no identity and a constant skin tone (ch. 6.2.2): identity and appearance are
learned from the images alone. Its per-frame towers start from the committed MoFA encoder
(expression, pose and light), its identity branch and face model from scratch.

All networks are evaluated on the same held-out people (each frame as an image): FML from the
person's 4 frames and from each frame alone, next to the mean face, the committed full-model
encoder, and the runs of `benchmarks/correctives.py` when they exist (the deficient base
alone and with correctives, the full model fine-tuned), so that the table answers ch. 5 and 6
together; FML's 4-frame identity is also compared person by person with the mean identity
and with its one-frame identity (`paired`). Writes `benchmarks/results/fml_ict<TAG>.json` and
`fml_ict<TAG>_modes.png`.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

ENCODER = Path(__file__).resolve().parent / "results" / "mofa_ict_encoder_run_xz128k.pt"


def modes_figure(net, model, codes, path: Path) -> None:
    """The learned identity modes that vary most over the held-out people: each mode's
    displacement along the normal (mm, scaled by its coefficient's spread), on the mean face;
    and the learned mean appearance."""
    import matplotlib
    from _figures import save_png

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np
    import torch

    from mi_face.nets.fml import ocl

    V, n = model.mean_shape, model.vertex_normals()
    face = model.face_mask
    spread = codes.std(0)
    top = np.argsort(-spread)[:3]
    with torch.no_grad():
        basis = ocl(net.identity_basis, net.complement)
        G = basis.shape[0] // 3
        fields = []
        for k in top:
            t = basis[:, k].reshape(G, 3) * float(spread[k])
            d = torch.sparse.mm(net.skinning, t).numpy()
            fields.append((f"identity mode {k}", (d * n).sum(1)))
        albedo = net.appearance_mean.numpy()
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.6), dpi=90)
    for ax, (title, field) in zip(axes[:3], fields, strict=True):
        lim = max(float(np.abs(field[face]).max()), 1e-6)
        sc = ax.scatter(V[face, 0], V[face, 1], c=field[face], s=1.5, cmap="coolwarm",
                        vmin=-lim, vmax=lim)
        fig.colorbar(sc, ax=ax, fraction=0.046, label="mm along the normal")
        ax.set_title(title)
    axes[3].scatter(V[face, 0], V[face, 1], c=np.clip(albedo[face], 0, 1) ** (1 / 2.2), s=1.5)
    axes[3].set_title("learned mean appearance")
    for ax in axes:
        ax.set_aspect("equal")
        ax.axis("off")
    fig.tight_layout()
    save_png(fig, path)


def table(result: dict) -> str:
    """The held-out errors of every network (docs/mofa.md reads this too)."""
    mean = result["mean_face_mm"]
    lines = ["| network | frames | geometric (mm) | removed vs mean face | inner face (mm) | "
             "identity (mm) | photometric | training |", "|" + "---|" * 8]
    for r in result["rows"]:
        lines.append(f"| {r['name']} | {r['frames']} | {r['geometric_mm']:.3f} | "
                     f"{100 * (1 - r['geometric_mm'] / mean):.0f} % | "
                     f"{r['geometric_inner_mm']:.3f} | {r['identity_mm']:.3f} | "
                     f"{r['photometric']:.3f} | {r['training']} |")
    lines.append(f"\nMean face on these {result['val_images']} held-out images "
                 f"({result['val_images'] // result['frames']} people): {mean:.2f} mm "
                 f"(mean identity under the true expression: "
                 f"{result['identity_baseline_mm']:.2f} mm).")
    if "paired" in result:
        p = result["paired"]
        a, b = p["vs_mean_identity"], p["vs_one_frame"]
        lines.append(f"FML's {result['frames']}-frame identity is better than the mean "
                     f"identity for {a['better']} of {p['people']} people ({a['mean_gain_mm']:.3f} "
                     f"mm, Wilcoxon p = {a['p_value']:.2g}) and than its one-frame identity "
                     f"for {b['better']} ({b['mean_gain_mm']:.3f} mm, p = {b['p_value']:.2g}).")
    return "\n".join(lines)


def paired(per_image: dict, frames: int) -> dict:
    """Per held-out person (the mean over its frames): how many are reconstructed with a
    better identity from all frames than the mean identity gives, and than from one frame,
    with the two-sided Wilcoxon signed-rank p-value of each paired difference."""
    import numpy as np
    from scipy.stats import wilcoxon

    def person(key):
        return np.asarray(per_image[key]).reshape(-1, frames).mean(1)

    many = person("identity_mm")
    out = {"people": len(many)}
    for name, other in (("vs_mean_identity", person("identity_baseline_mm")),
                        ("vs_one_frame", person("identity_single_mm"))):
        d = other - many
        out[name] = {"better": int((d > 0).sum()), "mean_gain_mm": float(d.mean()),
                     "p_value": float(wilcoxon(d).pvalue) if np.any(d) else 1.0}
    return out


def _training(run: Path) -> str:
    cfg = json.loads((run / "config.json").read_text())
    seconds = sum(json.loads(x)["seconds"] for x in
                  (run / "log.jsonl").read_text().splitlines())
    return f"{cfg['steps']} steps x {cfg['batch_size']}, {seconds / 60:.0f} min"


def main() -> int:
    import numpy as np
    import torch

    from mi_face.data.corpus import Corpus, generate
    from mi_face.fileio import atomic_write_text
    from mi_face.model.importers import load_model
    from mi_face.nets.evaluate import evaluate, evaluate_fml
    from mi_face.nets.train import TrainConfig, load_encoder, train

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--people", type=int, default=200)
    ap.add_argument("--val-people", type=int, default=20)
    ap.add_argument("--frames", type=int, default=4)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--validate-every", type=int, default=0,
                    help="steps between validations on 10 held-out people (default: half "
                    "the run)")
    ap.add_argument("--batch-people", type=int, default=2)
    ap.add_argument("--lr", type=float, default=1e-4)
    ap.add_argument("--identity-dims", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--weights", type=json.loads, default={},
                    help='FML loss weights that differ from the thesis\' (losses.FMLWeights), '
                    'as JSON, e.g. \'{"smooth": 1e-5}\'')
    ap.add_argument("--fml-lr", type=json.loads, default={},
                    help="learning-rate multipliers of the identity branch and the learned "
                    "face model (nets.fml.FML_LR), as JSON, e.g. '{\"identity\": 100}'")
    ap.add_argument("--visibility", action="store_true",
                    help="mask the lanes the camera cannot see (TrainConfig.visibility)")
    ap.add_argument("--foreshortening", action="store_true",
                    help="weigh each lane's photometric residual by its view cosine "
                    "(TrainConfig.foreshortening)")
    ap.add_argument("--identity-features", default="branch", choices=("branch", "towers"),
                    help="what the identity heads read: branch (the thesis' identity branch) "
                    "or towers (the towers' pooled features; TrainConfig.identity_features)")
    ap.add_argument("--tag", default="", help="a name for this run: its folder and "
                    "fml_ict<TAG>.json (e.g. _s1500 for a longer run beside the default)")
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/mofa"))
    args = ap.parse_args()

    M = args.frames
    # The default 200 people keep the folder of the runs before `--people`; more people are
    # another corpus (a larger count would grow the default one under the other runs).
    data = args.output / (f"train_raster_frames{M}" + (
        f"_people{args.people}" if args.people != 200 else ""))
    val = args.output / f"val_raster_frames{M}"
    generate(data, args.people * M, "ict", 240, 64, seed=3, workers=args.workers,
             renderer="raster", frames=M)
    generate(val, args.val_people * M, "ict", 240, 64, seed=4, workers=args.workers,
             renderer="raster", frames=M)
    run = args.output / "fml" / f"fml{args.tag}"
    cfg = TrainConfig(data=str(data), val_data=str(val), out=str(run), network="fml",
                      init=str(ENCODER), width=32, grid=4, input_size=120,
                      batch_size=args.batch_people, steps=args.steps, lr=args.lr,
                      lr_schedule="cosine", landmarks=True, shift=8, gain=0.15, samples=2000,
                      part_lr={"translation_z": 1.0}, identity_dims=args.identity_dims,
                      fml_weights=args.weights, fml_lr=args.fml_lr,
                      visibility=args.visibility, foreshortening=args.foreshortening,
                      identity_features=args.identity_features,
                      appearance_dims=args.identity_dims, checkpoint_every=250,
                      validate_every=args.validate_every or max(250, args.steps // 2),
                      val_images=min(40, args.val_people * M))
    train(cfg, resume=True)
    truth = load_model("ict")
    val_corpus = Corpus(val)
    net, model, camera, _ = load_encoder(run / "checkpoint.pt")
    fml = evaluate_fml(net, model, camera, val_corpus, truth_model=truth, per_image=True)
    per_person = paired(fml.pop("per_image"), M)
    rows = []

    def add(name, frames, r, training, key=""):
        rows.append({"name": name, "frames": frames, "training": training,
                     "geometric_mm": r[f"geometric{key}_mm"],
                     "geometric_inner_mm": r[f"geometric{key}_inner_mm"],
                     "identity_mm": r[f"identity{key}_mm"], "photometric": r["photometric"],
                     "baseline_mm": r["baseline_mm"]})

    enc, m, cam, _ = load_encoder(ENCODER)
    add("full-model encoder (committed)", 1, evaluate(enc, m, cam, val_corpus,
                                                      truth_model=truth), "-")
    for name, folder in (("deficient base (10 identity modes), fine-tuned", "base"),
                         ("deficient base + correctives, fine-tuned", "multilevel"),
                         ("deficient base + correctives without reflectance priors",
                          "multilevel_free"),
                         ("full model, fine-tuned", "full")):
        ckpt = args.output / "correctives" / folder / "checkpoint.pt"
        if ckpt.is_file():
            n, m, cam, _ = load_encoder(ckpt)
            r = evaluate(n, m, cam, val_corpus, truth_model=truth)
            if folder.startswith("multilevel"):  # its final level
                r = {**r, "geometric_mm": r["geometric_final_mm"],
                     "geometric_inner_mm": r["geometric_final_inner_mm"],
                     "photometric": r["photometric_final"]}
            add(name, 1, r, _training(ckpt.parent))
    add("FML, one frame", 1, fml, _training(run), "_single")
    add(f"FML, {M} frames", M, fml, _training(run))
    with torch.no_grad():
        alphas = []
        for start in range(0, len(val_corpus), M):
            b = val_corpus.get(list(range(start, start + M)))
            x = torch.from_numpy(b["images"]).permute(0, 3, 1, 2).contiguous()
            alphas.append(net.eval()(x, M).alpha.numpy())
    modes_figure(net, model, np.concatenate(alphas),
                 Path(f"benchmarks/results/fml_ict{args.tag}_modes.png"))
    result = {"model": "ict", "renderer": "raster", "people": args.people,
              "val_images": len(val_corpus), "frames": M, "steps": args.steps,
              "batch_people": args.batch_people, "lr": args.lr,
              "identity_dims": args.identity_dims, "weights": args.weights,
              "fml_lr": args.fml_lr, "visibility": args.visibility,
              "foreshortening": args.foreshortening,
              "identity_features": args.identity_features,
              "mean_face_mm": fml["baseline_mm"],
              "identity_baseline_mm": fml["identity_baseline_mm"], "rows": rows, "fml": fml,
              "paired": per_person,
              "validation": [json.loads(x) for x in
                             (run / "val.jsonl").read_text().splitlines()]}
    atomic_write_text(Path(f"benchmarks/results/fml_ict{args.tag}.json"),
                      json.dumps(result, indent=1))
    print(table(result))
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
