"""Face detection, 68-point iBUG and dense landmarks for real photos: image -> faces.

    from mi_face.detect import detector
    faces = detector("dlib").detect(image)     # image: (H, W, 3) linear RGB, as read_image
    faces[0].box, faces[0].landmarks           # largest face first; (68, 2) px, OpenCV coords

A backend is a class with `detect(image) -> list[Face]`; each ships its weights inside a
package from the registry, so nothing is downloaded at run time. Backends:

- `dlib`: dlib's HOG face detector, each detection confirmed by its CNN detector, and its
  68-point iBUG shape predictor (the weights of the `face_recognition_models` package; the
  predictor was trained on the iBUG 300-W data, which is licensed for research use only).
  `pip install mi_face[detect]`.
- `dlib-hog`: the same without the CNN's confirmation: faster, more false faces.
- `mediapipe`: MediaPipe's BlazeFace and its 478-point face mesh (`Face.dense`), the 68 iBUG
  points picked from the mesh; Apache-2.0 models. `pip install mi_face[dense]`. Where its
  points sit on a face model is that model's dense correspondence (`detect.correspondence`).

Landmarks are in continuous pixel coordinates (the first pixel's centre at 0.5), the
convention of `mi_face.data.landmarks2d`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ConfigError

BACKENDS = ("dlib", "dlib-hog", "mediapipe")
INSTALL_HINT = "install the detector extra: pip install 'mi_face[detect]'"
INSTALL_HINT_DENSE = "install the dense detector extra: pip install 'mi_face[dense]'"


@dataclass(frozen=True)
class Face:
    """One detected face: `box` (x0, y0, x1, y1) px, the detector's `score`, `landmarks`
    (68, 2) px and their per-point `confidence` (68,) in [0, 1]; a dense detector's points
    (P, 2) px in `dense`."""

    box: tuple[float, float, float, float]
    score: float
    landmarks: np.ndarray
    confidence: np.ndarray
    dense: np.ndarray | None = None

    def scaled(self, s: float) -> Face:
        """The face in an image scaled by `s` (continuous pixel coordinates scale exactly)."""
        return Face(box=tuple(float(v) * s for v in self.box), score=self.score,
                    landmarks=self.landmarks * s, confidence=self.confidence,
                    dense=None if self.dense is None else self.dense * s)

    @property
    def size(self) -> float:
        """The box's side (px): the geometric mean of its width and height."""
        x0, y0, x1, y1 = self.box
        return float(np.sqrt(max(x1 - x0, 0.0) * max(y1 - y0, 0.0)))


def box_iou(a, b) -> float:
    """Intersection over union of two (x0, y0, x1, y1) boxes."""
    x0, y0, x1, y1 = max(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), min(a[3], b[3])
    inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
    area = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / max(area, 1e-9)


class DetectorMissing(ConfigError):
    """The detector's package is not installed."""


def detector(name: str = "dlib"):
    """The detector backend `name` (see the module docstring)."""
    if name not in BACKENDS:
        raise ConfigError(f"unknown detector {name!r}; choose from {', '.join(BACKENDS)}")
    if name == "mediapipe":
        from .mediapipe_backend import MediaPipeDetector

        return MediaPipeDetector()
    from .dlib_backend import DlibDetector

    return DlibDetector(verify=name == "dlib")


def available() -> list[str]:
    """The backends whose packages are installed."""
    from importlib.util import find_spec

    dlib = find_spec("dlib") is not None and find_spec("face_recognition_models") is not None
    return [n for n in BACKENDS if (find_spec("mediapipe") is not None if n == "mediapipe"
                                    else dlib)]
