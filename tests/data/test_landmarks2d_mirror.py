"""The mirror re-ordering of the 68 iBUG landmarks (training augmentation)."""

import numpy as np

from mi_face.camera import Camera
from mi_face.data.landmarks2d import MIRROR, mirror_landmarks


def test_mirror_order_is_a_pairing():
    assert np.array_equal(np.sort(MIRROR), np.arange(68))
    assert np.array_equal(MIRROR[MIRROR], np.arange(68))
    # On the face's midline: nose bridge and tip, chin, lip centres.
    assert set(np.flatnonzero(MIRROR == np.arange(68))) == {8, 27, 28, 29, 30, 33, 51, 57, 62,
                                                           66}


def test_mirrored_landmarks_of_a_frontal_symmetric_face_are_its_own(builtin):
    cam = Camera.from_fov(240, 240, 25)
    V = builtin.mean_shape.astype(np.float64)
    uv = cam.project_posed(V[builtin.landmarks], np.zeros(3), np.array([0.0, 0.0, 600.0]))
    m, c = mirror_landmarks(uv, np.ones(68), 240)
    assert np.abs(m - uv).max() < 0.5  # px: the mean face is symmetric about x = 0
    assert np.abs(uv[MIRROR] - uv).max() > 10  # while the unmirrored order is far from it
    back, _ = mirror_landmarks(m, c, 240)
    assert np.allclose(back, uv, atol=1e-4)
