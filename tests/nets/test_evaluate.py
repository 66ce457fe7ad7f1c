"""The geometric scores of `mi-face eval`: the split into identity and expression, and the
do-nothing baseline."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mi_face.metrics import geometric_error
from mi_face.nets.evaluate import geometry_parts, mean_face_errors


@pytest.fixture()
def truth(builtin):
    rng = np.random.default_rng(0)
    c = builtin.layout().default()
    return dataclasses.replace(c, alpha=rng.normal(0, 0.8, c.alpha.shape),
                               delta=rng.normal(0, 0.8, c.delta.shape))


def test_geometry_parts_charge_each_part_only_its_own_error(builtin, truth):
    V_true = builtin.shape(truth.alpha, truth.delta)
    exact = geometry_parts(builtin, truth, truth, V_true)
    assert exact["identity_mm"] < 1e-6 and exact["expression_mm"] < 1e-6
    base = mean_face_errors(builtin, truth, V_true)
    assert base["identity_mm"] > 0.1 and base["expression_mm"] > 0.1
    # A prediction with the mean identity and the true expression: only the identity errs,
    # by exactly its baseline.
    wrong_id = dataclasses.replace(truth, alpha=np.zeros_like(truth.alpha))
    parts = geometry_parts(builtin, wrong_id, truth, V_true)
    assert parts["expression_mm"] < 1e-6
    assert parts["identity_mm"] == pytest.approx(base["identity_mm"])


def test_mean_face_errors_are_the_baselines(builtin, truth):
    V_true = builtin.shape(truth.alpha, truth.delta)
    base = mean_face_errors(builtin, truth, V_true)
    assert base["geometric_mm"] == pytest.approx(
        geometric_error(builtin, builtin.mean_shape.astype(np.float64), V_true))
    # The baselines are what a prediction of the mean identity / the neutral expression costs.
    mean = builtin.layout().default()
    assert base["identity_mm"] == geometry_parts(
        builtin, dataclasses.replace(truth, alpha=mean.alpha), truth, V_true)["identity_mm"]
    assert base["expression_mm"] == geometry_parts(
        builtin, dataclasses.replace(truth, delta=mean.delta), truth, V_true)["expression_mm"]
    assert all(v < 1e-6 for v in mean_face_errors(
        builtin, mean, builtin.shape(mean.alpha, mean.delta)).values())
