"""Where a dense detector's points sit on a face model: its dense correspondence.

Made by measurement, not by hand: the detector runs on path-traced faces of the model
(`data.synthetic.make_case`: random identity, expression, pose within +-45 degrees of yaw, HDR
light and background), and each detected point's camera ray is intersected with the rendered
mesh. The hit triangle and barycentrics name a point of the model's *topology*, the same for
every identity and expression, and place it on the mean shape. Over the views, a point's
placements agree where the detector reads a fixed place on the face (a lip corner) and scatter
where it does not (an outline point that follows the silhouette, a point the face hides from
the camera, an iris on a model without eyeballs):

- its position is the mean of the placements within INLIER_MM of their median;
- it is kept when at least MIN_INLIER_SHARE of the views place it as an inlier (a ray that
  misses the model's face area counts against it) and the inliers' RMS distance from their
  mean (`spread_mm`) is below MAX_SPREAD_MM;
- it is stored as the corner nearest that position of the triangles it hit (the landmark
  terms work on vertices), so a point lies within half an edge of where the detector puts it.

The detector's noise is measured on the same views: per kept point, the per-axis RMS of its
distance from where its vertex projects (over every view: the errors as a fit meets them), in
units of the face's box size (`noise_share`). A point weighs (median / noise_share)^2, at most
1 (`weights`). The errors are correlated over the points (a network's smooth error field), so
the noise the fit assumes for a point of weight 1, `sigma_share` times the box size, is the
median point's times `noise_scale`: the factor with which the landmark stage fits the
measured views best (`fitting.dense.calibrate_noise`; those views are drawn apart from the
benchmark's faces).

The files are data, like the models' landmark maps:
`mi_face/detect/correspondences/<detector>_<topology>.json` for the built-in and ICT models
(made by `mi-face model correspondence`), the user's cache for others. The measurement itself
is `detect.measure` (it renders, so it sits above the integrators; its thresholds are there).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ConfigError

PACKAGED = Path(__file__).with_name("correspondences")


@dataclass(frozen=True)
class DenseCorrespondence:
    """Per detector point (P of them): the model `vertices` (P,) it sits on (-1 where it is
    not used), the RMS `spread_mm` (P,) of its placements over the views and its measured
    `noise_share` (P,) (NaN where unused; see the module docstring)."""

    detector: str
    topology: str
    vertices: np.ndarray
    spread_mm: np.ndarray
    noise_share: np.ndarray
    views: int
    noise_scale: float = 1.0  # see the module docstring

    @property
    def used(self) -> np.ndarray:
        return self.vertices >= 0

    @property
    def sigma_share(self) -> float:
        """The noise of a point of weight 1 as the fit assumes it, in units of the face's box
        size: the median point's, times `noise_scale`."""
        return float(np.median(self.noise_share[self.used])) * self.noise_scale

    def error_px(self, points: np.ndarray, camera, vertices: np.ndarray, code) -> float:
        """The mean distance (px) of detected dense `points` (P, 2) from where their vertices
        of the true shape `vertices` project under `code`'s pose (the used points)."""
        truth = camera.project_posed(vertices[self.vertices[self.used]], code.rotation,
                                     code.translation)
        return float(np.linalg.norm(points[self.used] - truth, axis=1).mean())

    def weights(self) -> np.ndarray:
        """(P,) per-point inverse-variance weight relative to the median point, at most 1; 0
        where unused."""
        median = float(np.median(self.noise_share[self.used]))
        s = np.maximum(np.nan_to_num(self.noise_share, nan=np.inf), median)
        return np.where(self.used, (median / s) ** 2, 0.0)

    def to_json(self) -> str:
        def floats(a, digits):
            return [None if not np.isfinite(v) else round(float(v), digits) for v in a]

        return json.dumps({"detector": self.detector, "topology": self.topology,
                           "views": self.views, "vertices": self.vertices.tolist(),
                           "spread_mm": floats(self.spread_mm, 3),
                           "noise_share": floats(self.noise_share, 5),
                           "noise_scale": self.noise_scale}, indent=0)

    @classmethod
    def from_json(cls, text: str) -> DenseCorrespondence:
        d = json.loads(text)

        def floats(a):
            return np.array([np.nan if v is None else v for v in a], np.float64)

        return cls(d["detector"], d["topology"], np.asarray(d["vertices"], np.int64),
                   floats(d["spread_mm"]), floats(d["noise_share"]), int(d["views"]),
                   float(d.get("noise_scale", 1.0)))


def topology_key(model) -> str:
    """A short fingerprint of the model's mesh (its triangles): what a correspondence is of."""
    t = np.ascontiguousarray(model.triangles, dtype=np.int64)
    return hashlib.sha1(t.tobytes() + str(model.n_vertices).encode()).hexdigest()[:12]


def _file_name(detector: str, model) -> str:
    return f"{detector}_{topology_key(model)}.json"


def user_file(detector: str, model) -> Path:
    from ..resources import cache_dir

    return cache_dir() / "correspondences" / _file_name(detector, model)


def correspondence_file(model, detector: str) -> Path | None:
    """Where the model's correspondence for `detector` is: packaged, else in the user's
    cache; None when it has none."""
    for path in (PACKAGED / _file_name(detector, model), user_file(detector, model)):
        if path.is_file():
            return path
    return None


def load_correspondence(model, detector: str) -> DenseCorrespondence:
    """The model's correspondence for `detector` (`correspondence_file`)."""
    path = correspondence_file(model, detector)
    if path is not None:
        return DenseCorrespondence.from_json(path.read_text())
    raise ConfigError(f"model {model.name!r} has no dense correspondence for the {detector} "
                      f"detector yet; make it once with: mi-face model correspondence MODEL "
                      f"--detector {detector}")
