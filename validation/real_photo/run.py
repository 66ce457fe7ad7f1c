"""`mi-face fit` on a real photo with given landmarks: scikit-image's astronaut.

    python validation/real_photo/run.py [--model builtin|ict] [-o validation/real_photo/out]

Writes the photo (NASA's public-domain portrait of Eileen Collins, `skimage.data.astronaut()`)
as an sRGB PNG, fits it with the landmarks mi_face ships (`mi_face/data/astronaut.pts`, dlib's
68-point predictor, see detect_landmarks.py) through the default stages, and saves a figure
(photo | overlay | raster of the fit, cropped to the face) to
validation/figures/real_photo_astronaut_<model>.png. There is no ground truth: the figure and
fit.json's energies and landmark residuals are what to look at.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
LANDMARKS = Path(__file__).parents[2] / "mi_face" / "data" / "astronaut.pts"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="builtin")
    ap.add_argument("-o", "--output", type=Path, default=HERE / "out")
    args = ap.parse_args()

    try:
        import skimage.data
    except ImportError:
        print("this needs scikit-image (pip install -e .[dev]): the photo ships with it",
              file=sys.stderr)
        return 2
    from PIL import Image

    from mi_face.cli import main as cli
    from mi_face.data.landmarks2d import read_landmarks

    out = args.output / args.model
    args.output.mkdir(parents=True, exist_ok=True)
    photo = args.output / "astronaut.png"
    Image.fromarray(skimage.data.astronaut()).save(photo)
    rc = cli(["fit", str(photo), "--landmarks", str(LANDMARKS), "--model", args.model, "-o",
              str(out), "--overwrite"])
    if rc:
        return rc
    pts, _ = read_landmarks(LANDMARKS)
    lo, hi = pts.min(0), pts.max(0)
    half = 0.95 * (hi - lo).max()
    cx, cy = (lo + hi) / 2 - [0, 0.15 * (hi - lo)[1]]
    box = tuple(int(round(v)) for v in (cx - half, cy - half, cx + half, cy + half))
    panels = [Image.open(f).convert("RGB").crop(box).resize((320, 320), Image.LANCZOS)
              for f in (photo, out / "astronaut_overlay.png", out / "astronaut_raster.png")]
    fig = Image.new("RGB", (3 * 320, 320))
    for i, p in enumerate(panels):
        fig.paste(p, (320 * i, 0))
    dst = HERE.parent / "figures" / f"real_photo_astronaut_{args.model}.png"
    fig.save(dst)
    log = json.loads((out / "fit.json").read_text())["log"]
    print(f"landmark RMS {np.round(log[0]['landmark_rms_px'], 2)} px; stage seconds "
          + ", ".join(f"{e['stage']} {e['seconds']:.2f}" for e in log) + f"; figure {dst}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
