"""Property-based checks (hypothesis): random landmark sets, codes and corrupted files meet
a clean error or a plausible result, never a traceback, a NaN or an implausible success."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mi_face.camera import Camera
from mi_face.errors import CodeError, LandmarkError, MiFaceError

CAM = Camera.from_fov(96, 96, 25)
# Derandomized: the same examples every run, so that CI never fails by chance; a case found
# failing stays as an @example.
SETTINGS = settings(max_examples=25, deadline=None, derandomize=True, database=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture,
                                           HealthCheck.too_slow])


@pytest.fixture(scope="module")
def small(builtin):
    return builtin.truncated(8, 6, 4)


@pytest.fixture(scope="module")
def true_landmarks(small):
    from mi_face.data.synthetic import make_case

    case = make_case(small, CAM, np.random.default_rng(3), kind="raster")
    return case.landmarks, case.confidence


def _assert_plausible(model, x):
    from mi_face.integrators.render import check_renderable

    assert np.all(np.isfinite(x))
    check_renderable(model, model.layout().split(x), CAM)  # raises CodeError if not


landmark_sets = st.one_of(
    # anything at all, mostly garbage
    st.lists(st.tuples(st.floats(-200, 300), st.floats(-200, 300)), min_size=68, max_size=68),
    # all at one point, or on a line
    st.tuples(st.floats(0, 96), st.floats(0, 96)).map(lambda p: [p] * 68),
    st.tuples(st.floats(0, 96), st.floats(0, 96), st.floats(-1, 1)).map(
        lambda a: [(a[0] + t, a[1] + a[2] * t) for t in np.linspace(-30, 30, 68)]),
)


@SETTINGS
@given(points=landmark_sets)
def test_random_landmarks_give_a_clean_error_or_a_plausible_fit(small, points):
    from mi_face.fitting import FitSettings, Observation, fit

    pts = np.asarray(points, dtype=np.float64)
    obs = Observation(np.zeros((96, 96, 3), np.float32), pts, np.ones(68))
    try:
        r = fit(small, CAM, [obs], FitSettings(stages=("landmarks",)), progress=lambda m: None)
    except LandmarkError:
        return
    _assert_plausible(small, r.x[0])


@SETTINGS
@given(noise=st.floats(0, 3), n_out=st.integers(0, 12), offset=st.floats(100, 10000),
       seed=st.integers(0, 2**16))
def test_noisy_landmarks_with_outliers_fit_plausibly(small, true_landmarks, noise, n_out,
                                                     offset, seed):
    """A face's landmarks with detection noise and up to 12 gross outliers: the fit leaves the
    outliers out (or refuses the set) and keeps the face plausible."""
    from mi_face.fitting import FitSettings, Observation, fit

    pts, conf = true_landmarks
    rng = np.random.default_rng(seed)
    pts = pts + rng.normal(0, noise, pts.shape)
    bad = rng.choice(68, n_out, replace=False)
    pts[bad] += offset * rng.choice([-1, 1], (n_out, 2))
    obs = Observation(np.zeros((96, 96, 3), np.float32), pts, conf.copy())
    try:
        r = fit(small, CAM, [obs], FitSettings(stages=("landmarks",)), progress=lambda m: None)
    except LandmarkError:
        return
    _assert_plausible(small, r.x[0])
    kept = np.setdiff1d(np.flatnonzero(conf > 0), r.log[0]["landmarks_left_out"][0])
    assert not np.intersect1d(kept, bad).size  # no gross outlier survives
    assert r.log[0]["landmark_rms_px"][0] < 3 * max(noise, 1.0)


codes = st.fixed_dictionaries({
    "alpha": st.one_of(st.floats(-1e31, 1e31), st.sampled_from([np.nan, np.inf])),
    "z": st.one_of(st.floats(-2000, 5000), st.just(np.nan)),
    "x": st.floats(-3000, 3000),
    "yaw": st.floats(-7, 7),
})


@SETTINGS
@given(c=codes)
# inside the image and in front of the camera, but turned away from it: black (issue 45)
@example(c={"alpha": 0.0, "z": 166.0, "x": -85.0, "yaw": -2.0})
def test_random_codes_are_refused_or_render_a_face(small, c):
    from mi_face.integrators.render import check_renderable, render_image

    lay = small.layout()
    code = lay.default()
    code.alpha = np.full(lay.n_id, c["alpha"])
    code.translation = np.array([c["x"], 0.0, c["z"]])
    code.rotation = np.array([0.0, c["yaw"], 0.0])
    try:
        code = check_renderable(small, code, CAM)
    except CodeError:
        return
    img = render_image(small, code, CAM, "raster")
    assert np.all(np.isfinite(img)) and img.max() > 0


def _valid_files(tmp, small):
    """One valid file per loader, and the loader."""
    import torch

    from mi_face.data.images import read_image, write_png
    from mi_face.data.landmarks2d import read_landmarks, write_pts
    from mi_face.model.face_model import FaceModel
    from mi_face.nets.checkpoints import load_checkpoint

    small.save(tmp / "m.npz")
    write_png(tmp / "i.png", np.random.default_rng(0).uniform(0, 1, (24, 24, 3)))
    write_pts(tmp / "l.pts", np.random.default_rng(0).uniform(10, 80, (68, 2)))
    small.layout().save(small.layout().default(), tmp / "c.json")
    torch.save({"step": 3, "weights": torch.ones(4)}, tmp / "k.pt")
    (tmp / "j.json").write_text(json.dumps({"landmarks": np.ones((68, 2)).tolist()}))
    return {"m.npz": FaceModel.load, "i.png": read_image, "l.pts": read_landmarks,
            "c.json": small.layout().load, "k.pt": load_checkpoint, "j.json": read_landmarks}


@SETTINGS
@given(which=st.sampled_from(["m.npz", "i.png", "l.pts", "c.json", "k.pt", "j.json"]),
       cut=st.floats(0, 1), flips=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)),
                                           max_size=8))
def test_corrupted_files_give_one_clean_error(small, tmp_path_factory, which, cut, flips):
    tmp = tmp_path_factory.mktemp("files")
    loaders = _valid_files(tmp, small)
    data = bytearray((tmp / which).read_bytes())
    for pos, byte in flips:
        data[int(pos * (len(data) - 1))] = byte
    data = data[: max(1, int(cut * len(data)))] if cut < 0.98 else data
    (tmp / which).write_bytes(bytes(data))
    try:
        loaders[which](tmp / which)
    except MiFaceError:
        pass
