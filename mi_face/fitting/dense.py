"""The noise a fit should assume for a dense detector's points, calibrated on the views its
correspondence was measured on (`detect.measure`).

A fit that counts each of ~250 points as an independent measurement trusts them far more than
they deserve: the detector's errors are a smooth field over the face (a network's output), and
the landmark stage then bends the identity to follow it. Rather than guess a correlation
model, the scale of the assumed noise is chosen from NOISE_SCALES where the landmark stage
recovers the measured views' true shapes best (their geometric error after similarity
alignment, `metrics.geometric_error`). The views are path-traced faces with known shape drawn
apart from the benchmark's, so this is calibration on training data, not on the benchmark.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import MiFaceError
from .landmark_init import fit_landmarks_robust
from .problem import DETECTED_NOISE_PX, DensePoints

NOISE_SCALES = (1.0, 1.5, 2.0, 3.0, 4.0, 6.0)


def calibrate_noise(model, correspondence, views, progress=print) -> tuple[float, dict]:
    """(the best noise scale, {scale: mean geometric error mm}) of the landmark stage fitted
    from the dense points of `views` (`detect.measure.View`)."""
    from ..metrics import geometric_error

    on = correspondence.used
    base = dataclasses.replace(correspondence, noise_scale=1.0)
    errors = {}
    for scale in NOISE_SCALES:
        e = []
        for v in views:
            dense = DensePoints(v.points[on], correspondence.vertices[on],
                                base.weights()[on], scale * base.sigma_share * v.size)
            try:
                f = fit_landmarks_robust(model, v.camera, np.zeros((68, 2)), np.zeros(68),
                                         DETECTED_NOISE_PX, dense=dense)
            except MiFaceError:  # a view the robust stage refuses counts as the mean face
                e.append(geometric_error(model, model.mean_shape.astype(np.float64),
                                         v.vertices))
                continue
            e.append(geometric_error(model, model.shape(f.code.alpha, f.code.delta),
                                     v.vertices))
        errors[scale] = float(np.mean(e))
        progress(f"  noise x{scale:g}: landmark stage {errors[scale]:.2f} mm on the views")
    return min(errors, key=errors.get), errors
