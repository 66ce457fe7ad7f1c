"""What a user waits for: the whole `mi-face fit CLIP` command, cold and warm.

    python benchmarks/video_command.py [--clip d19] [--frames 120]

Runs the command as a user does (a new process each time) on a shared clip's first frames,
with every export: first with an empty mi_face cache (cold: the model imported and its
caches built, Dr.Jit's kernels compiled), then again with that cache (warm), and once more
warm with --stages landmarks --no-overlay (the animation exports alone). Prints the seconds
and frames per second of each and writes results/video_command.json.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clip", default="d19")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--output", type=Path, default=ROOT / "benchmarks" / "results" /
                    "video_command.json")
    args = ap.parse_args()

    from mi_face.bench.real import real_data_dir

    clip = real_data_dir() / "videos" / f"{args.clip}.mp4"
    work = Path(tempfile.mkdtemp(prefix="mi_face_video_command."))
    env = {**os.environ, "MI_FACE_CACHE": str(work / "cache")}
    runs = []
    for name, extra in (("cold", []), ("warm", []),
                        ("warm, landmarks only, no overlay", ["--stages", "landmarks",
                                                              "--no-overlay"])):
        out = work / f"out{len(runs)}"
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "mi_face.cli", "fit", str(clip), "--model",
                            "ict", "--end", str(args.frames), "-o", str(out), "--json",
                            *extra], capture_output=True, text=True, env=env)
        seconds = time.perf_counter() - t0
        if r.returncode:
            print(r.stderr[-2000:], file=sys.stderr)
            return r.returncode
        summary = json.loads(r.stdout)
        runs.append({"run": name, "seconds": seconds, "frames": summary["frames_fitted"],
                     "frames_per_second": summary["frames_fitted"] / seconds,
                     "steps": summary["seconds"]})
        print(f"{name}: {seconds:.1f} s, {runs[-1]['frames_per_second']:.1f} frames/s",
              flush=True)
    args.output.write_text(json.dumps({"clip": args.clip, "frames": args.frames,
                                       "runs": runs}, indent=1))
    print(table(json.loads(args.output.read_text())))
    return 0


def table(result: dict) -> str:
    lines = [f"`mi-face fit {result['clip']}.mp4 --model ict --end {result['frames']}`, the "
             "whole command:", "", "| run | seconds | frames/s | tracking | identity | "
             "photometric | frames | overlay |", "|---|---|---|---|---|---|---|---|"]
    for r in result["runs"]:
        s = r["steps"]
        lines.append(f"| {r['run']} | {r['seconds']:.1f} | {r['frames_per_second']:.1f} | "
                     f"{s['track']:.1f} | {s['identity']:.1f} | "
                     f"{s.get('photometric', 0):.1f} | {s['frames']:.1f} | "
                     f"{s['overlay']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
