"""What the fitting tests share: a small built-in model (8 identity, 6 expression, 4 albedo
modes) that keeps every solve quick, and a fit of two images of one person."""

from __future__ import annotations

import numpy as np
import pytest


@pytest.fixture(scope="module")
def small(builtin):
    return builtin.truncated(8, 6, 4)


@pytest.fixture(scope="module")
def two_image_fit(small):
    """fit(camera, settings, **case options): the pipeline on two synthetic images of one
    person (cases 8a and 8b), with their exact landmarks; returns the FitResult."""
    from mi_face.data.synthetic import make_case
    from mi_face.fitting import Observation, fit

    def run(camera, settings, **case):
        rng = np.random.default_rng(8)
        a, b = (make_case(small, camera, rng, **case) for _ in range(2))
        return fit(small, camera, [Observation(c.image, c.landmarks, c.confidence.copy())
                                   for c in (a, b)], settings, progress=lambda m: None)

    return run
