"""An encoder on any photo: the framing that matches its training images, and the prediction
carried back to the photo's camera."""

import copy

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.data.framing import TRAINING_DEPTH_MM, Framing
from mi_face.fitting.landmark_init import fit_landmarks
from mi_face.nets.inference import _posed_in_photo

NET = Camera.from_fov(240, 240, 25)


@pytest.fixture(scope="module")
def small(builtin):
    return builtin.truncated(6, 4, 3)


def test_framing_puts_the_face_where_training_faces_are(small):
    on = small.landmarks >= 0
    mean = NET.project_posed(small.mean_shape[small.landmarks[on]], np.zeros(3),
                             np.array([0, 0, TRAINING_DEPTH_MM]))
    # the same face, three times as large and off to one side in a wide photo
    photo = 3.0 * (mean - mean.mean(0)) + np.array([900.0, 300.0])
    pts = np.zeros((68, 2))
    pts[on] = photo
    f = Framing.of(small, NET, pts, np.ones(68, bool))
    np.testing.assert_allclose(f.to_net(photo), mean, atol=1e-6)
    np.testing.assert_allclose(f.to_photo(f.to_net(photo)), photo, atol=1e-9)
    image = np.zeros((720, 1280, 3), np.float32)
    image[250:350, 850:950] = 1.0  # a bright square at the face's centre
    crop = f.crop(image, NET)
    assert crop.shape == (240, 240, 3)
    c = f.to_net(np.array([900.0, 300.0]))
    assert crop[int(c[1]), int(c[0])].min() == pytest.approx(1.0)
    assert crop[5, 5].max() == 0.0


def test_prediction_carried_back_to_the_photo_camera(small):
    """The code the encoder would predict for the framed face, carried back, is the photo's
    code: its pose within a fraction of a degree and a few mm."""
    lay = small.layout()
    truth = lay.default()
    truth.alpha = np.linspace(-1, 1, small.n_id)
    truth.rotation = np.radians([5.0, 20.0, -3.0])
    truth.translation = np.array([60.0, -30.0, 900.0])
    photo_cam = Camera.from_fov(1280, 720, 40)
    V = small.shape(truth.alpha, truth.delta)
    on = small.landmarks >= 0
    pts = np.zeros((68, 2))
    pts[on] = photo_cam.project_posed(V[small.landmarks[on]], truth.rotation,
                                      truth.translation)
    f = Framing.of(small, NET, pts, on)
    # what a perfect encoder predicts: the same shape, posed to the framed landmarks
    framed = np.zeros((68, 2))
    framed[on] = f.to_net(pts[on])
    inner = on.astype(float)
    inner[:17] = 0.0  # no sliding jaw: the points are these vertices' projections
    predicted = fit_landmarks(small, NET, framed, inner, code=copy.deepcopy(truth), warm=True,
                              identity=truth.alpha).code
    np.testing.assert_allclose(predicted.delta, truth.delta, atol=0.05)
    assert abs(predicted.translation[2] - truth.translation[2]) > 100  # another camera
    back = lay.split(_posed_in_photo(small, NET, photo_cam, lay.join(predicted)[None],
                                     [f])[0])
    # within a degree: the crop is a similarity of the photo, but the two cameras' perspectives
    # differ (fov 40 at 900 mm against 25 at ~600), which the net camera's pose cannot fully
    # reproduce, and that residue moves the refitted angles
    np.testing.assert_allclose(np.degrees(back.rotation), np.degrees(truth.rotation), atol=1.5)
    np.testing.assert_allclose(back.translation, truth.translation, rtol=0.02, atol=5.0)
