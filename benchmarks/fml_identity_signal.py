"""Does FML's loss carry the identity? A per-person fit of the shared identity under it.

    python benchmarks/fml_identity_signal.py [--run benchmarks/results/mofa/fml/fml]
                                             [--people 5] [--smooth 1e-3 1e-5 0]
                                             [--appearance learned free true]
                                             [--start network|truth] [--visibility]
                                             [--append]

For held-out people of the multi-frame corpus (`benchmarks/fml.py` makes both the corpus and
the run), the trained FML network's codes are the start; then the person's identity
coefficients alpha (shared by its frames) and its per-frame codes (pose, light, expression) are
optimised together under the FML loss (`nets.fml.FMLDecoder`, Adam, 300 steps) with the
learned bases held, for each graph-smoothness weight in `--smooth` and each appearance in
`--appearance`: the network's (`learned`), its appearance code beta fitted as well (`free`), or
the person's true albedo (`true`, an oracle: what the loss carries once the appearance is
right). `--start truth` starts from the true per-frame codes and the basis' best identity
instead (does the loss keep it there?); `--visibility` masks the lanes the camera cannot see
(`nets.decoder.CameraVisibility`); `--append` adds the rows to the output's. If the loss
carried the identity, the fitted identity would approach the best the learned basis can
express (the least-squares fit of the true identity offset, "basis"); the mean identity is
the do-nothing baseline. Identity error: the identity under the true expression against the
truth, mm per vertex over the face area after similarity alignment (as `mi-face eval`).
Writes benchmarks/results/fml_identity_signal.json and prints the table.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import numpy as np

STEPS = 300


def person_fit(net, dec, truth_model, frames_model, batch, M: int,
               appearance: str = "learned", start: str = "network") -> dict:
    """The identity errors of one person: mean identity, the network's, the learned basis'
    best, and the jointly optimised one; and how far alpha moved. `appearance`: the albedo
    the fit renders; `start`: the network's codes, or the truth (the true per-frame codes and
    the basis' best identity; see the module docstring)."""
    import torch

    from mi_face.metrics import geometric_error
    from mi_face.nets.fml import FMLCode, ocl

    tl = truth_model.layout()
    truths = [tl.split(batch["codes"][f].astype(np.float64)) for f in range(M)]

    def identity_error(offset: np.ndarray) -> float:
        return float(np.mean([geometric_error(
            frames_model, frames_model.shape(None, t.delta) + offset,
            truth_model.shape(t.alpha, t.delta)) for t in truths]))

    images = torch.from_numpy(batch["images"]).permute(0, 3, 1, 2).contiguous()
    with torch.no_grad():
        code = net.eval()(images, M)
        Q = ocl(net.identity_basis, net.complement)
        G = Q.shape[0] // 3
        basis = torch.stack([torch.sparse.mm(net.skinning, Q[:, k].reshape(G, 3)).ravel()
                             for k in range(Q.shape[1])], 1).double().numpy()
    true_offset = (truth_model.shape(truths[0].alpha, None) - truth_model.mean_shape).ravel()
    best, *_ = np.linalg.lstsq(basis, true_offset, rcond=None)
    alpha, per_frame = code.alpha.clone(), code.frames.clone()
    if start == "truth":
        fl = frames_model.layout()
        none = np.zeros(0)
        per_frame = torch.tensor(np.stack([fl.join(dataclasses.replace(t, alpha=none, beta=none))
                                           for t in truths]), dtype=torch.float32)
        alpha = torch.tensor(best[None], dtype=torch.float32)
    alpha0 = alpha.clone()
    alpha.requires_grad_(True)
    per_frame.requires_grad_(True)
    beta = code.beta.clone().requires_grad_(appearance == "free")
    groups = [{"params": [alpha], "lr": 0.1}, {"params": [per_frame], "lr": 5e-3}]
    if appearance == "free":
        groups.append({"params": [beta], "lr": 0.1})
    opt = torch.optim.Adam(groups)
    true_albedo = torch.from_numpy(truth_model.albedo(truths[0].beta).astype(np.float32))
    img = torch.from_numpy(batch["images"]).float()
    lm, conf = (torch.from_numpy(batch[k]).float() for k in ("landmarks", "confidence"))
    losses = []
    for _ in range(STEPS):
        t = (Q @ alpha.T).T.reshape(1, G, 3)
        offset = torch.sparse.mm(net.skinning, t[0]).reshape(1, -1)
        if appearance == "true":
            albedo = true_albedo.reshape(1, -1)
        else:
            albedo = net.appearance_mean.reshape(1, -1) + beta @ net.appearance_basis.reshape(
                beta.shape[1], -1)
        loss = dec(FMLCode(per_frame, alpha, beta, t, offset.repeat_interleave(M, 0),
                           albedo.repeat_interleave(M, 0)), img, M, lm, conf).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    return {"mean_identity_mm": identity_error(np.zeros((frames_model.n_vertices, 3))),
            "network_mm": identity_error(code.vertex_offset[0].double().numpy().reshape(-1, 3)),
            "basis_best_mm": identity_error((basis @ best).reshape(-1, 3)),
            "fitted_mm": identity_error(offset.detach().double().numpy().reshape(-1, 3)),
            "alpha_moved": float((alpha.detach() - alpha0).norm()),
            "loss_start": losses[0], "loss_end": float(np.mean(losses[-10:]))}


def table(result: dict) -> str:
    lines = ["| start | camera visibility | appearance | graph smoothness weight | "
             "mean identity (mm) | network (mm) | "
             "learned basis, best (mm) | fitted under the FML loss (mm) | alpha moved | "
             "loss (start -> end) |",
             "|" + "---|" * 10]
    for r in result["rows"]:
        m = {k: np.mean([p[k] for p in r["people"]]) for k in r["people"][0]}
        lines.append(f"| {r['start']} | {'ray cast' if r['visibility'] else 'back faces'} | "
                     f"{r['appearance']} | "
                     f"{r['smooth']:g} | "
                     f"{m['mean_identity_mm']:.3f} | {m['network_mm']:.3f} | "
                     f"{m['basis_best_mm']:.3f} | {m['fitted_mm']:.3f} | "
                     f"{m['alpha_moved']:.3f} | {m['loss_start']:.4f} -> {m['loss_end']:.4f} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, default=Path("benchmarks/results/mofa/fml/fml"))
    ap.add_argument("--val", type=Path,
                    default=Path("benchmarks/results/mofa/val_raster_frames4"))
    ap.add_argument("--people", type=int, default=5)
    ap.add_argument("--smooth", type=float, nargs="+", default=[1e-3, 1e-5, 0.0])
    ap.add_argument("--appearance", nargs="+", default=["learned"],
                    choices=["learned", "free", "true"])
    ap.add_argument("--start", default="network", choices=["network", "truth"])
    ap.add_argument("--append", action="store_true",
                    help="add the rows to --output's (the same run's) instead of replacing them")
    ap.add_argument("--visibility", action="store_true",
                    help="the decoder's lanes masked by camera visibility (a ray cast)")
    ap.add_argument("-o", "--output", type=Path,
                    default=Path("benchmarks/results/fml_identity_signal.json"))
    args = ap.parse_args()

    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.losses import FMLWeights
    from mi_face.model.importers import load_model
    from mi_face.nets.fml import FMLDecoder, deformation_graph, frame_model
    from mi_face.nets.train import load_encoder

    net, model, camera, cfg = load_encoder(args.run / "checkpoint.pt")
    truth, val = load_model("ict"), Corpus(args.val)
    M = val.manifest.get("frames", 1)
    if M < 2 or args.people * M > len(val):
        from mi_face.errors import ConfigError

        raise ConfigError(f"{args.val}: {len(val)} images of {M} frames per person; "
                          f"--people {args.people} needs a multi-frame corpus of "
                          f"{args.people * M} or more")
    graph = deformation_graph(model, cfg.graph_nodes)
    weights = FMLWeights(**cfg.fml_weights)
    rows = []
    if args.append and args.output.is_file():
        earlier = json.loads(args.output.read_text())
        if earlier["run"] != str(args.run):
            from mi_face.errors import ConfigError

            raise ConfigError(f"{args.output} holds fits of {earlier['run']}, not {args.run}: "
                              "--append adds rows of the same run only")
        rows = earlier["rows"]
    for appearance in args.appearance:
        for smooth in args.smooth:
            dec = FMLDecoder(model, graph, camera, dataclasses.replace(weights, smooth=smooth),
                             cfg.samples or None, visibility=args.visibility)
            people = [person_fit(net, dec, truth, frame_model(model),
                                 val.get(list(range(p * M, (p + 1) * M))), M, appearance,
                                 args.start)
                      for p in range(args.people)]
            rows.append({"start": args.start, "visibility": args.visibility,
                         "appearance": appearance, "smooth": smooth,
                         "people": people})
            print(f"  {appearance} appearance, smooth {smooth:g}: fitted "
                  f"{np.mean([p['fitted_mm'] for p in people]):.3f} mm", flush=True)
    result = {"run": str(args.run), "steps": STEPS, "frames": M, "rows": rows}
    atomic_write_text(args.output, json.dumps(result, indent=1))
    print("\n" + table(result) + f"\n\nwrote {args.output}")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
