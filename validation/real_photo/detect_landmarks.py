"""How `astronaut.pts` was made: dlib's 68-point iBUG predictor on scikit-image's astronaut.

Not part of mi_face (dlib is not a dependency); run it in a separate environment:

    python -m venv /tmp/det && /tmp/det/bin/pip install dlib-bin==20.0.1.post1 \\
        face_recognition_models==0.3.0 scikit-image numpy
    /tmp/det/bin/python validation/real_photo/detect_landmarks.py

The photo is NASA's portrait of Eileen Collins (public domain), shipped with scikit-image as
`skimage.data.astronaut()`. The topmost detection is the face (dlib also fires on a patch of
the suit, lower down); its 68 points are written in the iBUG .pts format, 0-based pixel coordinates.
"""

from pathlib import Path

import dlib
import face_recognition_models
import numpy as np
import skimage.data


def main() -> None:
    img = skimage.data.astronaut()
    faces = dlib.get_frontal_face_detector()(img, 1)
    face = min(faces, key=lambda r: r.top())
    predictor = dlib.shape_predictor(face_recognition_models.pose_predictor_model_location())
    pts = np.array([[p.x, p.y] for p in predictor(img, face).parts()], float)
    lines = ["version: 1", "n_points: 68", "{", *(f"{x:.1f} {y:.1f}" for x, y in pts), "}"]
    out = Path(__file__).with_name("astronaut.pts")
    out.write_text("\n".join(lines) + "\n")
    print(f"wrote {out}: 68 points in x {pts[:, 0].min():.0f}..{pts[:, 0].max():.0f}, "
          f"y {pts[:, 1].min():.0f}..{pts[:, 1].max():.0f}")


if __name__ == "__main__":
    main()
