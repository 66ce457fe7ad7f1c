"""Mesh autoencoders at equal latent size: 001 Tables 1-3 and 000's part manipulation, measured.

    python benchmarks/mesh_autoencoders.py [--model builtin|ict] [--identities 60]
                                           [--latent 16] [--epochs-scale 1] [-o DIR]

1. A mesh dataset from the face model (`mi-face mesh-ae data`): identities x (neutral + every
   named expression at 2 random intensities), on the face region decimated 4x.
2. Interpolation (random 9:1 split, 001 Table 1): PCA, CoMA, the FeaStNet AE and VAE (Table 3),
   the locally weighted AE.
3. Extrapolation (one expression held out, 001 Table 2): PCA and CoMA for three expressions.
4. LWAE part manipulation (000 Fig. 18) and the ablations of 000 ch. VI.C (no local weights,
   no projections, no cycle loss, K = 5): for 10 random test pairs, every part code is moved
   from source to target; reported is the share of the displacement energy inside the part's
   region (the vertices its weight map dominates) next to the region's share of the vertices.
5. Figures: VAE prior samples, the LWAE part-interpolation sequences with distance heat maps.

Every run lives in its own folder under -o and is skipped when its metrics exist (resumable);
the tables are printed and written to mesh_ae_<model>.json beside the figures.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

HELD_OUT = {"builtin": ("jawOpen", "mouthSmile_R", "browDown_R"),
            "ict": ("jawOpen", "mouthSmile_L", "browDown_L")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="builtin")
    ap.add_argument("--identities", type=int, default=60)
    ap.add_argument("--latent", type=int, default=16)
    ap.add_argument("--epochs-scale", type=float, default=1.0,
                    help="multiply every run's epochs (1: about 50 min on 2 cores)")
    ap.add_argument("--pairs", type=int, default=10)
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results/mesh_ae"))
    ap.add_argument("--results", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()

    from mi_face.fileio import atomic_write_text
    from mi_face.model.importers import load_model
    from mi_face.nets.mesh.data import MeshDataset, generate
    from mi_face.nets.mesh.train import MeshAEConfig, train

    out = args.output
    data = out / f"{args.model}.npz"
    if not data.is_file():
        generate(load_model(args.model), args.identities, seed=0).save(data)
    ds = MeshDataset.load(data)
    print(f"dataset: {len(ds)} meshes of {ds.n_vertices} vertices, "
          f"{len(ds.label_names)} classes ({ds.source})")

    def ep(n: int) -> int:
        return max(1, int(round(n * args.epochs_scale)))

    def run(name: str, **kw) -> dict:
        folder = out / f"{args.model}_{name}"
        if (folder / "metrics.json").is_file():
            return json.loads((folder / "metrics.json").read_text())
        print(f"== {name}")
        cfg = MeshAEConfig(data=str(data), out=str(folder), latent=args.latent, **kw)
        return train(cfg, resume=True)

    interp = {
        "PCA": run("pca", model="pca"),
        "CoMA": run("coma", model="coma", epochs=ep(20)),
        "FeaStNet AE": run("feast", model="feast", epochs=ep(4)),
        "FeaStNet VAE": run("feast_vae", model="feast_vae", epochs=ep(4), kl_warmup=200),
        "LWAE (K=4)": run("lwae", model="lwae", epochs=ep(8)),
    }
    extrap = {e: {"PCA": run(f"pca_x_{e}", model="pca", split=f"extrapolation:{e}"),
                  "CoMA": run(f"coma_x_{e}", model="coma", epochs=ep(10),
                              split=f"extrapolation:{e}")}
              for e in HELD_OUT.get(args.model, ds.label_names[1:4])}
    variants = [("full", "lwae", {}),
                ("no local weights", "lwae_no_weights", {"variant": "no_weights"}),
                ("no projections", "lwae_no_projection", {"variant": "no_projection"}),
                ("no cycle loss", "lwae_no_cycle", {"cycle_weight": 0.0}),
                ("K = 5", "lwae_k5", {"parts": 5})]
    ablations = {}
    for label, name, kw in variants:
        run(name, model="lwae", epochs=ep(8), **kw)
        ablations[label] = out / f"{args.model}_{name}"
    locality = {name: _locality(folder / "checkpoint.pt", args.pairs)
                for name, folder in ablations.items()}
    figures = _figures(out, args, ablations["full"] / "checkpoint.pt",
                       out / f"{args.model}_feast_vae" / "checkpoint.pt", args.results)
    result = {"model": args.model, "dataset": ds.source, "meshes": len(ds),
              "vertices": ds.n_vertices, "latent": args.latent,
              "epochs_scale": args.epochs_scale, "interpolation": interp,
              "extrapolation": extrap, "lwae_locality": locality, "figures": figures}
    atomic_write_text(args.results / f"mesh_ae_{args.model}.json",
                      json.dumps(result, indent=1, default=float))
    print(_tables(result))
    return 0


def _locality(ckpt: Path, pairs: int) -> dict:
    from mi_face.nets.mesh.train import evaluate, interpolate_part, load_trained

    rng = np.random.default_rng(0)
    trained = load_trained(ckpt)
    m = evaluate(trained)
    n_test = m["n_test"]
    rows = []
    for _ in range(pairs):
        s, t = rng.choice(n_test, 2, replace=False)
        rows += interpolate_part(trained, int(s), int(t), steps=2)["parts"]
    parts = sorted({r["part"] for r in rows})
    per_part = [{"part": k,
                 "inside_share": float(np.mean([r["inside_share"] for r in rows
                                                if r["part"] == k])),
                 "area_share": float(np.mean([r["area_share"] for r in rows
                                              if r["part"] == k]))} for k in parts]
    return {"per_part": per_part, "inside_share": float(np.mean([r["inside_share"]
                                                                for r in rows])),
            "area_share": float(np.mean([r["area_share"] for r in rows])),
            "mean_mm": m["mean_mm"], "std_mm": m["std_mm"]}


def _figures(out: Path, args, lwae_ckpt: Path, vae_ckpt: Path, results: Path) -> dict:
    import shutil

    from mi_face.nets.mesh.outputs import write_interpolation, write_samples

    figs = {}
    for name, make in (("vae_samples", lambda d: write_samples(vae_ckpt, d, 8, seed=1)),
                       ("lwae_parts", lambda d: write_interpolation(lwae_ckpt, d, 0, 1, 5))):
        folder = out / f"{args.model}_{name}"
        png = results / f"mesh_ae_{args.model}_{name}.png"
        shutil.copyfile(make(folder)["picture"], png)
        figs[name] = str(png)
    return figs


def _tables(r: dict) -> str:
    lines = [f"## Interpolation (random 9:1 split), latent {r['latent']}, {r['meshes']} meshes "
             f"of {r['vertices']} vertices", "",
             "| model | mean error (mm) | std (mm) | median (mm) | parameters | train (s) |",
             "|---|---|---|---|---|---|"]
    for name, m in r["interpolation"].items():
        lines.append(f"| {name} | {m['mean_mm']:.3f} | {m['std_mm']:.3f} | "
                     f"{m['median_mm']:.3f} | {m['parameters']} | {m['train_seconds']:.0f} |")
    base = next(iter(r["interpolation"].values()))["baseline_mean_mm"]
    lines += ["", f"Do-nothing baseline (the training mean mesh): {base:.3f} mm.", "",
              "## Extrapolation (expression held out)", "",
              "| held-out expression | PCA mean (std) | CoMA mean (std) |", "|---|---|---|"]
    for e, d in r["extrapolation"].items():
        lines.append(f"| {e} | {d['PCA']['mean_mm']:.3f} ({d['PCA']['std_mm']:.3f}) | "
                     f"{d['CoMA']['mean_mm']:.3f} ({d['CoMA']['std_mm']:.3f}) |")
    lines += ["", "## LWAE part locality (share of displacement energy inside the part)", "",
              "| variant | inside share | region's vertex share | recon. mean (mm) |",
              "|---|---|---|---|"]
    for name, d in r["lwae_locality"].items():
        lines.append(f"| {name} | {d['inside_share']:.3f} | {d['area_share']:.3f} | "
                     f"{d['mean_mm']:.3f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
