"""What a user waits for: `mi-face fit` on a real photo, cold and warm.

    python benchmarks/photo_speed.py [--model builtin ict] [--images 24] [--detector dlib]

Cold: one photo, one fresh process, from the command to the last file written (`mi-face fit
astronaut.png --stages landmarks,opt`, the face detected), the median of 3 runs, split into
start-up (`mi-face --help`), the stages (fit.json) and the rest (model load, detection,
writing). Warm: a batch of `--images` photos in one process (`fit --each`, the same 512x512
photo copied), per image medians of the whole and of reading, detection, each stage and
writing. The astronaut is scikit-image's (dev extra); the detector dlib's (detect extra) or
MediaPipe's (dense extra, its dense points fitted). Writes benchmarks/results/photo_speed.json
(dlib) or photo_speed_<detector>.json and prints the table.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

STAGES = ("landmarks", "opt")


def wall(cmd: list[str]) -> tuple[float, str]:
    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"{' '.join(cmd)} failed: {r.stderr[-500:]}")
    return time.perf_counter() - t0, r.stdout


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", nargs="+", default=["builtin", "ict"])
    ap.add_argument("--images", type=int, default=24)
    ap.add_argument("--detector", default="dlib")
    ap.add_argument("-o", "--output", type=Path)
    args = ap.parse_args()
    args.output = args.output or Path("benchmarks/results") / (
        "photo_speed.json" if args.detector == "dlib" else f"photo_speed_{args.detector}.json")

    import skimage.data
    from PIL import Image

    from mi_face.detect import detector
    from mi_face.fitting import FitSettings
    from mi_face.fitting.photos import fit_each
    from mi_face.model.importers import load_model

    tmp = Path(tempfile.mkdtemp(prefix="photo_speed_"))
    photo = tmp / "astronaut.png"
    Image.fromarray(skimage.data.astronaut()).save(photo)
    cli = [sys.executable, "-m", "mi_face.cli"]
    startup = float(np.median([wall([*cli, "--help"])[0] for _ in range(3)]))
    rows = []
    for name in args.model:
        cold = []
        for k in range(3):
            out = tmp / f"cold_{name}_{k}"
            seconds, stdout = wall([*cli, "fit", str(photo), "--model", name, "--stages",
                                    ",".join(STAGES), "--detector", args.detector, "-o",
                                    str(out), "--json"])
            log = {e["stage"]: e["seconds"] for e in json.loads(stdout)["log"]}
            cold.append({"seconds": seconds, **{s: log[s] for s in STAGES}})
        batch = tmp / f"batch_{name}"
        batch.mkdir()
        for i in range(args.images):
            shutil.copy(photo, batch / f"p{i:02d}.png")
        model = load_model(name)
        det = detector(args.detector)
        t0 = time.perf_counter()
        summary = fit_each([batch], tmp / f"warm_{name}", model,
                           FitSettings(stages=STAGES), detector=det, show_bar=False,
                           progress=lambda m: None)
        batch_seconds = time.perf_counter() - t0
        fitted = [r for r in summary["rows"] if r["status"] == "fitted"][1:]  # first compiles
        med = {k: float(np.median([r[k] for r in fitted]))
               for k in ("seconds", "read_seconds", "detect_seconds", "landmarks_seconds",
                         "opt_seconds", "fit_seconds")}
        med["write_seconds"] = float(np.median(
            [r["seconds"] - r["read_seconds"] - r["detect_seconds"] - r["fit_seconds"]
             for r in fitted]))
        c = {k: float(np.median([r[k] for r in cold])) for k in cold[0]}
        c["startup"] = startup
        c["other"] = c["seconds"] - startup - sum(c[s] for s in STAGES)
        rows.append({"model": name, "cold": c, "warm": med, "batch_images": args.images,
                     "batch_seconds": batch_seconds})
        print(f"  {name}: cold {c['seconds']:.2f} s, warm {med['seconds']:.2f} s per image")
    shutil.rmtree(tmp, ignore_errors=True)
    result = {"photo": "skimage astronaut, 512x512", "stages": list(STAGES),
              "detector": args.detector, "rows": rows}
    args.output.parent.mkdir(parents=True, exist_ok=True)
    from mi_face.fileio import atomic_write_text

    atomic_write_text(args.output, json.dumps(result, indent=1))
    print("\n" + table(result) + f"\n\nwrote {args.output}")
    return 0


def table(result: dict) -> str:
    lines = ["| model | run | per image | start-up | read | detection | landmarks | Opt | "
             "writing | model load, detection, writing |", "|" + "---|" * 10]
    for r in result["rows"]:
        c, w = r["cold"], r["warm"]
        lines.append(f"| {r['model']} | cold (one photo, one process) | {c['seconds']:.2f} s | "
                     f"{c['startup']:.2f} s | - | - | {c['landmarks']:.2f} s | {c['opt']:.2f} s "
                     f"| - | {c['other']:.2f} s |")
        lines.append(f"| {r['model']} | warm ({r['batch_images']} photos, one process) | "
                     f"{w['seconds']:.2f} s | - | {w['read_seconds']:.2f} s | "
                     f"{w['detect_seconds']:.2f} s | {w['landmarks_seconds']:.2f} s | "
                     f"{w['opt_seconds']:.2f} s | {w['write_seconds']:.2f} s | - |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, "photo_speed.py"))
