"""The path-traced stage: its gradient against finite differences, what it recovers, the
pipeline's use of it and its refusals."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.data.synthetic import make_case
from mi_face.errors import ConfigError
from mi_face.fitting import FitSettings, Observation, PathSettings, fit_path
from mi_face.fitting.path_stage import PathEnergy, _meshes, face_pixels
from mi_face.integrators import path

CAM = Camera.from_fov(64, 64, 25)


@pytest.fixture(scope="module")
def case(small):
    """A path-traced face under a random SH light (which the stage's map can show)."""
    return make_case(small, CAM, np.random.default_rng(5), spp=64)


def _truth(small, case):
    return small.layout().join(case.code)[None], [small.albedo(case.code.beta)]


def _perturbed(small, case):
    """The true code moved as a fit's start might be: 1.5 mm sideways, turned 1 degree,
    other identity and albedo."""
    X, albedo = _truth(small, case)
    s = small.layout().slices()
    X = X.copy()
    X[0, s["translation"].start] += 1.5
    X[0, s["rotation"].start + 1] += 0.02
    X[0, s["alpha"]][:3] += 0.5
    X[0, s["beta"].start] += 0.5
    return X, albedo


def test_mesh_of_the_code_and_its_derivative(small, case):
    """The Mitsuba mesh the stage writes is the model's posed shape, and its derivative with
    respect to the code (the chain rule below Mitsuba's leaves) matches finite differences."""
    from mi_face.backend import dr, mi
    from mi_face.integrators.device_model import DeviceModel

    X, _ = _perturbed(small, case)
    lay = small.layout()
    dm = DeviceModel(small)
    w = np.random.default_rng(1).normal(size=(small.n_vertices, 3))

    def numpy_value(x):
        V, _, A = path.face_geometry(small, lay.split(x))
        return float((w * V).sum() + (w * A).sum())

    xt = mi.TensorXf(X.astype(np.float32))
    dr.enable_grad(xt)
    (P, R), = _meshes(dm, xt, lay, 1)[1]
    V, _, A = path.face_geometry(small, lay.split(X[0]))
    assert np.allclose(np.array(P).T, V, atol=1e-2) and np.allclose(np.array(R).T, A, atol=1e-5)
    dr.backward(dr.sum(dr.ravel(P) * mi.Float(w.ravel().astype(np.float32)))
                + dr.sum(dr.ravel(R) * mi.Float(w.ravel().astype(np.float32))))
    g = np.array(dr.grad(xt)).ravel()
    s = lay.slices()
    for k in [s["translation"].start, s["rotation"].start + 1, s["alpha"].start,
              s["delta"].start, s["beta"].start]:
        d = np.zeros(lay.size)
        d[k] = 1e-3
        fd = (numpy_value(X[0] + d) - numpy_value(X[0] - d)) / 2e-3
        assert g[k] == pytest.approx(fd, rel=2e-3, abs=1e-2), k


def test_gradient_matches_finite_differences(small, case):
    """The energy's gradient (image term without the boundary passes, landmarks, prior) along
    the code and the light against central differences of the same samples."""
    from mi_face.backend import dr, mi

    X, albedo = _perturbed(small, case)
    obs = Observation(case.image, case.landmarks, case.confidence.copy())
    energy = PathEnergy(small, CAM, X, [obs], albedo,
                        PathSettings(spp=128, robust=False))
    s = small.layout().slices()

    def value(x, grad=False):
        xt = mi.TensorXf(np.asarray(x, np.float32))
        if grad:
            dr.enable_grad(xt)
        e, objective, _ = energy(xt, seed=3)
        if not grad:
            return float(e[0])
        dr.backward(objective)
        return np.array(dr.grad(xt)).ravel()

    g = value(X, grad=True)
    for k, h in [(s["translation"].start, 0.3), (s["alpha"].start, 0.05),
                 (s["beta"].start, 0.05), (s["gamma"].start + 11, 0.02)]:
        d = np.zeros(X.shape)
        d[0, k] = h
        fd = (value(X + d) - value(X - d)) / (2 * h)
        assert g[k] == pytest.approx(fd, rel=0.25), k


def test_the_stage_moves_a_shifted_face_back(small, case):
    """From the true code shifted by 4 mm sideways, without landmarks, the photometric term
    alone brings the face most of the way back."""
    X, albedo = _truth(small, case)
    s = small.layout().slices()
    start = X.copy()
    start[0, s["translation"].start] += 4.0
    r = fit_path(small, CAM, start, [Observation(case.image)], albedo,
                 PathSettings(iterations=60, seconds=60.0))
    err = abs(r.x[0, s["translation"].start] - X[0, s["translation"].start])
    assert err < 1.5, err
    assert r.iterations == 60 and np.mean(r.energies[-5:]) < np.mean(r.energies[:3])


def test_pipeline_runs_the_stage_and_keeps_one_identity(small, two_image_fit):
    settings = FitSettings(stages=("landmarks", "opt", "path"), path=PathSettings(iterations=3)
                           ).with_opt(iterations=1, samples=300)
    r = two_image_fit(CAM, settings, spp=16)
    s = small.layout().slices()
    assert np.allclose(r.x[0, s["alpha"]], r.x[1, s["alpha"]])
    assert np.allclose(r.x[0, s["beta"]], r.x[1, s["beta"]])
    assert not np.allclose(r.snapshots["path"][0], r.snapshots["opt"][0])
    entry = next(e for e in r.log if e["stage"] == "path")
    assert entry["iterations"] == 3 and entry["resolution"] == [64, 64]


def test_a_large_photo_renders_reduced(small, case):
    big = Camera.from_fov(128, 128, 25)
    img = np.repeat(np.repeat(case.image, 2, 0), 2, 1)
    X, albedo = _truth(small, case)
    r = fit_path(small, big, X, [Observation(img)], albedo,
                 PathSettings(iterations=1, max_size=64))
    assert r.resolution == (64, 64)


def test_face_pixels_are_the_face_area_hits(small, case):
    V, _, _ = path.face_geometry(small, case.code)
    m = face_pixels(small, CAM, V, 0)
    assert m.shape == (64, 64) and m.sum() > 0
    assert (m & ~case.mask).sum() == 0  # inside the rendered face
    assert face_pixels(small, CAM, V, 2).sum() < m.sum()


def test_bad_settings_and_an_empty_view_are_refused(small, case):
    with pytest.raises(ConfigError, match="integrator must be one of"):
        PathSettings(integrator="path")
    with pytest.raises(ConfigError, match="positive time budget"):
        PathSettings(seconds=0)
    X, albedo = _truth(small, case)
    away = X.copy()
    away[0, small.layout().slices()["translation"].start] += 5000.0
    with pytest.raises(ConfigError, match="covers no pixel"):
        fit_path(small, CAM, away, [Observation(case.image)], albedo,
                 dataclasses.replace(PathSettings(), iterations=1))
