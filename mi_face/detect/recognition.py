"""dlib's face recognition network (a ResNet of 29 layers giving 128-number descriptors,
99.38 % on LFW; the weights `face_recognition_models` ships), the identity measure of PIE's
comparisons (thesis ch. 8.4, Table 8.3, uses the same network, King 2009).

    rec = FaceRecognizer()
    d = descriptor_distance(rec.descriptor(image_a, face_a), rec.descriptor(image_b, face_b))

Descriptors of one person lie closer than SAME_PERSON (dlib's threshold) on LFW.
"""

from __future__ import annotations

import numpy as np

from . import INSTALL_HINT, DetectorMissing, Face

RECOGNITION = "dlib_face_recognition_resnet_model_v1.dat"
SAME_PERSON = 0.6


class FaceRecognizer:
    def __init__(self):
        try:
            import dlib
        except ImportError:
            raise DetectorMissing(f"face recognition needs dlib: {INSTALL_HINT}") from None
        from .dlib_backend import PREDICTOR, _models_dir

        models = _models_dir()
        for f in (PREDICTOR, RECOGNITION):
            if not (models / f).is_file():
                raise DetectorMissing(f"{models / f} is missing: {INSTALL_HINT}")
        self._dlib = dlib
        self._predict = dlib.shape_predictor(str(models / PREDICTOR))
        self._net = dlib.face_recognition_model_v1(str(models / RECOGNITION))

    def descriptor(self, image: np.ndarray, face: Face) -> np.ndarray:
        """(128,) descriptor of the `face` detected in `image` ((H, W, 3) linear RGB)."""
        from ..data.color import linear_to_srgb8

        rgb = np.ascontiguousarray(linear_to_srgb8(np.asarray(image)[..., :3]))
        x0, y0, x1, y1 = (round(v) for v in face.box)
        shape = self._predict(rgb, self._dlib.rectangle(x0, y0, x1 - 1, y1 - 1))
        return np.array(self._net.compute_face_descriptor(rgb, shape), np.float64)


def descriptor_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Euclidean distance of two descriptors (< SAME_PERSON: the same person)."""
    return float(np.linalg.norm(np.asarray(a) - np.asarray(b)))
