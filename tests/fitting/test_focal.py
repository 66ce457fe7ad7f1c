"""The focal length as a free parameter of the landmark stage (`landmark_init.fit_focal`)."""

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.data.synthetic import make_case
from mi_face.fitting.landmark_init import fit_focal

DEFAULT = Camera.from_fov(96, 96, 25)


def landmarks_through(model, case, fov: float) -> np.ndarray:
    """The case's face seen by a camera of this field of view from the distance that keeps
    its size in the image: a wide angle is a close camera."""
    cam = Camera.from_fov(96, 96, fov)
    t = case.code.translation * [1, 1, cam.fy / DEFAULT.fy]
    defined = model.landmarks >= 0
    pts = np.zeros((68, 2))
    pts[defined] = cam.project_posed(case.vertices[model.landmarks[defined]],
                                     case.code.rotation, t)
    return pts


@pytest.fixture(scope="module")
def case(small):
    return make_case(small, DEFAULT, np.random.default_rng(0), kind="raster")


def test_a_close_wide_angle_camera_is_found_from_the_default(small, case):
    pts = landmarks_through(small, case, 60.0)
    cam, info = fit_focal(small, DEFAULT, [(pts, case.confidence, None)], sigma_px=0.5)
    assert 50 < info["fov_y_deg"] < 75
    assert cam.fx == pytest.approx(info["f_px"]) and cam.fy == pytest.approx(cam.fx)
    assert (cam.cx, cam.cy, cam.width) == (DEFAULT.cx, DEFAULT.cy, DEFAULT.width)
    assert info["energy"] < info["energy_f0"]
    # the same landmarks twice (two photos of one camera) tell the same focal length
    _, both = fit_focal(small, DEFAULT, [(pts, case.confidence, None)] * 2, sigma_px=0.5)
    assert both["fov_y_deg"] == pytest.approx(info["fov_y_deg"], rel=0.1)


def test_landmarks_of_the_default_camera_keep_it_near(small, case):
    """At 600 mm the perspective tells little: the estimate stays near the start (the 60
    degree case above moves 2-3x as far)."""
    pts = landmarks_through(small, case, 25.0)
    _, info = fit_focal(small, DEFAULT, [(pts, case.confidence, None)], sigma_px=0.5)
    assert 20 < info["fov_y_deg"] < 35


def test_images_without_landmarks_cannot_fit_a_focal_length(small, case, tmp_path):
    from mi_face.errors import MiFaceError
    from mi_face.fitting import FitSettings, Fitter, Observation
    from mi_face.fitting.photos import fit_people

    with pytest.raises(MiFaceError, match="fit-focal"):
        fit_people(Fitter(small, DEFAULT), [(["a"], [Observation(case.image)])],
                   FitSettings(stages=("opt",), fit_focal=True), tmp_path)


def test_a_fitter_of_one_camera_refuses_to_fit_the_focal_length(small, case):
    from mi_face.errors import ConfigError
    from mi_face.fitting import FitSettings, Fitter, Observation

    with pytest.raises(ConfigError, match="one camera"):
        Fitter(small, DEFAULT).fit([Observation(case.image, case.landmarks, case.confidence)],
                                   FitSettings(fit_focal=True), progress=lambda m: None)
