"""How well RigNet edits held-out faces of the generator (issue 48's targets for StyleRig).

    python benchmarks/stylerig.py [--rig CKPT ...] [--latents 96] [--optimised-steps 150]

Per checkpoint (`mi-face rig train`), on the prior latents of seed 1 whose faces dlib finds
(the training corpus's seed is 0): `nets.rig_metrics.measure_rig` (pose targets uniform in
+-30 degrees of yaw and pitch, expression and light transferred from another face), and the
same pose targets reached by optimising each latent on its own at two prices of moving the
other readings (`optimised_pose_edits`, keep 1 and 0.05): what the reader and generator allow
a per-face search, which RigNet's one pass is measured against. Writes results/stylerig.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", nargs="+", type=Path, default=[RESULTS / "stylerig_rignet.pt"])
    ap.add_argument("--latents", type=int, default=96)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--optimised-steps", type=int, default=150, help="0: skip the reference")
    ap.add_argument("-o", "--output", type=Path, default=RESULTS / "stylerig.json")
    args = ap.parse_args()

    import torch

    from mi_face.nets.rig_metrics import (
        POSE_AXES,
        measure_rig,
        optimised_pose_edits,
        pose_report,
        pose_targets,
    )
    from mi_face.nets.stylerig import build_rig_corpus, load_rig

    t0 = time.perf_counter()
    result = {"latents": args.latents, "seed": args.seed, "rigs": {}}
    corpora: dict = {}  # per reader: the held-out faces' readings are the reader's
    for path in args.rig:
        rig = load_rig(path)
        key = rig.reader.encoder_path
        if key not in corpora:
            corpora[key] = build_rig_corpus(rig.reader, args.latents, args.seed)
        corpus = corpora[key]
        t = time.perf_counter()
        report = measure_rig(rig, corpus, args.seed)
        report["seconds"] = time.perf_counter() - t
        report["network"] = rig.config.network
        report["keep"] = rig.config.keep
        report["reader"] = Path(key).stem
        report["steps"] = int(torch.load(path, weights_only=True)["step"])
        result["rigs"][path.stem] = report
        if path == args.rig[0]:
            first, first_corpus = rig, corpus
    result["faces"] = len(first_corpus)
    reader, lay = first.reader, first.reader.layout
    if args.optimised_steps:
        corpus = first_corpus
        spread = result["rigs"][args.rig[0].stem]["identity_spread_mm"]
        ref = {}
        for axis in POSE_AXES:
            targets = pose_targets(corpus.codes, lay, args.seed, axis)
            for keep in (1.0, 0.05):
                read = optimised_pose_edits(reader, corpus.z, corpus.codes, targets,
                                            corpus.codes.std(0), keep, args.optimised_steps)
                ref[f"{axis}, keep {keep:g}"] = pose_report(
                    reader.model, lay, corpus.codes, targets, None, None, spread, read=read)
        result["optimised"] = {"steps": args.optimised_steps, "reader": Path(
            reader.encoder_path).stem, **ref}
    result["seconds"] = time.perf_counter() - t0
    args.output.write_text(json.dumps(result, indent=1))
    print(table(result))
    print(f"wrote {args.output}")
    return 0


def table(result: dict) -> str:
    lines = [f"{result['faces']} held-out faces (of {result['latents']} latents, seed "
             f"{result['seed']}); pose: one angle set in +-30 deg, the other kept; each "
             "rig's edits read by its own reader", "",
             "| edits by | pose edit | within 5 deg | median pitch / yaw error | identity "
             "moved / spread | other parts moved (expression, light) |",
             "|---|---|---|---|---|---|"]

    def row(name, axis, p):
        k = p["kept"]
        return (f"| {name} | {axis} | {100 * p['within_tolerance']:.0f} % | "
                f"{p['pitch_error_deg']:.1f} / {p['yaw_error_deg']:.1f} deg | "
                f"{p['identity_ratio']:.2f} | {k['expression']:.3f}, {k['light']:.3f} |")

    for name, r in result["rigs"].items():
        for axis, p in r["pose"].items():
            lines.append(row(f"{name} ({r['network']}, keep {r['keep']:g}, {r['steps']} "
                             f"steps; reader {r['reader']})", axis, p))
    for name, p in result.get("optimised", {}).items():
        if name not in ("steps", "reader"):
            axis, keep = name.split(", ")
            lines.append(row(f"each latent optimised ({keep}, "
                             f"{result['optimised']['steps']} steps)", axis, p))
    lines += ["", "| edits by | expression nearer the target | distance to target / source / "
              "between | light nearer the target | distance to target / source / between |",
              "|---|---|---|---|---|"]
    for name, r in result["rigs"].items():
        e, li = r["expression"], r["light"]
        lines.append(f"| {name} | {100 * e['closer_to_target']:.0f} % | "
                     f"{e['distance_to_target']:.2f} / {e['distance_to_source']:.2f} / "
                     f"{e['source_to_target']:.2f} | {100 * li['closer_to_target']:.0f} % | "
                     f"{li['distance_to_target']:.2f} / {li['distance_to_source']:.2f} / "
                     f"{li['source_to_target']:.2f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
