"""Albedo detail outside a model's albedo space (`data.skin_detail`) and the detailed cases."""

from __future__ import annotations

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.data.skin_detail import detailed_albedo
from mi_face.data.synthetic import make_case
from mi_face.errors import ConfigError


def _outside_share(model, change: np.ndarray) -> float:
    """Share of an albedo change (N, 3) that the albedo basis cannot reach."""
    d = change.ravel()
    B = model.albedo_basis.reshape(model.n_alb, -1).T
    coef, *_ = np.linalg.lstsq(B, d, rcond=None)
    return float(np.linalg.norm(d - B @ coef) / np.linalg.norm(d))


def test_detail_lies_outside_the_albedo_space(builtin):
    rng = np.random.default_rng(0)
    _, _, beta = builtin.sample(rng)
    V = builtin.mean_shape.astype(np.float64)
    plain = builtin.albedo(beta)
    detailed = detailed_albedo(builtin, V, plain, np.random.default_rng(1))
    assert detailed.shape == plain.shape and np.isfinite(detailed).all()
    assert detailed.min() >= 0 and detailed.max() <= 1
    # A model sample is inside the space, as it should be; the detail mostly is not.
    assert _outside_share(builtin, plain - builtin.albedo_mean) < 1e-3
    assert _outside_share(builtin, detailed - plain) > 0.5
    again = detailed_albedo(builtin, V, plain, np.random.default_rng(1))
    np.testing.assert_array_equal(again, detailed)  # one seed, one face


def test_detailed_case_keeps_the_code_and_changes_the_image(builtin):
    cam = Camera.from_fov(64, 64, 25)
    a = make_case(builtin, cam, np.random.default_rng(4), kind="raster")
    b = make_case(builtin, cam, np.random.default_rng(4), kind="raster", appearance="detailed")
    np.testing.assert_array_equal(a.code.alpha, b.code.alpha)
    np.testing.assert_array_equal(a.landmarks, b.landmarks)
    face = a.mask & b.mask
    assert np.abs(a.image[face] - b.image[face]).mean() > 0.005
    with pytest.raises(ConfigError, match="appearance"):
        make_case(builtin, cam, np.random.default_rng(4), appearance="painted")
    with pytest.raises(ConfigError, match="background"):
        make_case(builtin, cam, np.random.default_rng(4), background_kind="sky")
