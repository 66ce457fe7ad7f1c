"""Faces framed as a network's training images were: the similarity of a photo's pixels that
puts a face's landmarks where, and as far apart as, the mean face's sit at the training
corpus's mean pose (`data.synthetic.make_case`: frontal on average, 560-640 mm in front of a
25-degree camera). An encoder's input on any photo (`nets.inference`) and the crops of a
real-photo corpus (`data.photo_corpus`) are framed by it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..errors import ConfigError

# The training corpus's mean pose (`data.synthetic.make_case`: frontal on average, 560-640 mm).
TRAINING_DEPTH_MM = 600.0


@dataclass(frozen=True)
class Framing:
    """The similarity that takes a photo's pixels to the network's: u_net = scale (u_photo -
    photo_centre) + net_centre."""

    scale: float
    photo_centre: np.ndarray
    net_centre: np.ndarray

    @classmethod
    def of(cls, model, net_camera: Camera, landmarks: np.ndarray, used: np.ndarray) -> Framing:
        """The framing that puts the `used` landmarks (68, 2) px where the mean face's
        landmarks are, as far apart, at the corpus's mean pose."""
        on = used & (model.landmarks >= 0)
        if on.sum() < 6:
            raise ConfigError("--init frames the face by its landmarks, but fewer than 6 of "
                              "them are usable")
        ref = net_camera.project_posed(model.mean_shape[model.landmarks[on]], np.zeros(3),
                                       np.array([0.0, 0.0, TRAINING_DEPTH_MM]))
        pts = np.asarray(landmarks, np.float64)[on]

        def spread(q):
            return float(np.linalg.norm(q - q.mean(0), axis=1).mean())

        return cls(spread(ref) / max(spread(pts), 1e-6), pts.mean(0), ref.mean(0))

    def to_photo(self, uv_net: np.ndarray) -> np.ndarray:
        return (np.asarray(uv_net) - self.net_centre) / self.scale + self.photo_centre

    def to_net(self, uv_photo: np.ndarray) -> np.ndarray:
        return self.scale * (np.asarray(uv_photo) - self.photo_centre) + self.net_centre

    def crop(self, image: np.ndarray, net_camera: Camera) -> np.ndarray:
        """The photo resampled to the network's (square) image."""
        from ..data.images import resample_square

        origin = self.to_photo(np.zeros(2))
        return resample_square(image, origin, net_camera.width / self.scale, net_camera.width)
