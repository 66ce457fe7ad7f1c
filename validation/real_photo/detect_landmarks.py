"""How `mi_face/data/astronaut.pts` was made: mi_face's dlib detector (its 68-point iBUG
predictor) on scikit-image's astronaut, NASA's public-domain portrait of Eileen Collins.

    python validation/real_photo/detect_landmarks.py      # needs mi_face[detect]

The same as `mi-face detect astronaut.png -o out` (out/astronaut.face0.pts). The file is
shipped so that the demo and the real-photo validation run without the detector.
"""

from pathlib import Path

import numpy as np
import skimage.data

from mi_face.data.color import srgb_to_linear
from mi_face.data.landmarks2d import write_pts
from mi_face.detect import detector

OUT = Path(__file__).parents[2] / "mi_face" / "data" / "astronaut.pts"


def main() -> None:
    image = srgb_to_linear(skimage.data.astronaut() / 255.0).astype(np.float32)
    pts = detector("dlib").detect(image)[0].landmarks
    write_pts(OUT, pts)
    print(f"wrote {OUT}: 68 points in x {pts[:, 0].min():.0f}..{pts[:, 0].max():.0f}, "
          f"y {pts[:, 1].min():.0f}..{pts[:, 1].max():.0f}")


if __name__ == "__main__":
    main()
