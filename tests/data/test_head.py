"""The whole head around ICT's face area (`data.head`) and the cases that show it."""

from __future__ import annotations

import numpy as np
import pytest

from mi_face.errors import ConfigError


@pytest.fixture(scope="module")
def head(ict_face, ict_npz):
    from mi_face.data.head import ict_head
    from mi_face.model.ict import load_ict_npz

    return ict_head(ict_face, load_ict_npz(ict_npz))


def test_the_head_extends_the_face_area(head, ict_face):
    from mi_face.data.head import ICT_PARTS, LEFT_OUT

    n = ict_face.n_vertices
    m = head.model
    left_out = sum(b - a for p, (a, b) in ICT_PARTS.items() if p in LEFT_OUT)
    assert m.n_vertices == ICT_PARTS["eyelashes"][1] - left_out
    np.testing.assert_array_equal(m.mean_shape[:n], ict_face.mean_shape)
    np.testing.assert_array_equal(m.id_basis[:, :n], ict_face.id_basis)
    np.testing.assert_array_equal(m.exp_basis[:, :n], ict_face.exp_basis)
    assert (head.part_of >= 0).all() and len(head.part_of) == m.n_vertices
    assert set(np.unique(head.eyeball)) == {-1, 0, 1}
    assert not any(p in head.parts for p in LEFT_OUT)


def test_its_albedo(head, ict_face):
    from mi_face.data.head import PART_ALBEDO, PUPIL, SCLERA

    beta = np.random.default_rng(1).normal(size=ict_face.albedo_basis.shape[0])
    shown = head.around(ict_face, np.random.default_rng(2))
    n = ict_face.n_vertices
    rho = shown.albedo(beta)
    np.testing.assert_allclose(rho[:n], ict_face.albedo(beta), atol=1e-6)
    teeth = head.part_of == head.parts.index("teeth")
    np.testing.assert_allclose(rho[teeth], np.broadcast_to(PART_ALBEDO["teeth"],
                                                           (teeth.sum(), 3)), atol=1e-6)
    eye = rho[head.eyeball >= 0]
    sclera = np.isclose(eye, SCLERA, atol=1e-6).all(1)
    pupil = np.isclose(eye, PUPIL, atol=1e-6).all(1)
    assert 0.5 < sclera.mean() < 0.98 and 0 < pupil.mean() < 0.1
    assert (~sclera & ~pupil).any()  # the iris
    # the neck follows the skin the code gives the face
    neck = np.flatnonzero(head.part_of == head.parts.index("head and neck"))
    from scipy.spatial import cKDTree

    near = cKDTree(ict_face.mean_shape).query(head.model.mean_shape[neck])[1]
    np.testing.assert_allclose(rho[neck], rho[near], atol=1e-6)


def test_a_case_with_the_head_is_the_same_case_with_eyes(ict_face, head):
    from mi_face.camera import Camera
    from mi_face.data.synthetic import make_case

    camera = Camera.from_fov(96, 96, 25)
    face = make_case(ict_face, camera, np.random.default_rng(3), kind="raster")
    whole = make_case(ict_face, camera, np.random.default_rng(3), kind="raster", head=head)
    np.testing.assert_array_equal(face.vertices, whole.vertices)
    np.testing.assert_array_equal(face.landmarks, whole.landmarks)
    np.testing.assert_array_equal(face.mask, whole.mask)  # the face area's pixels, as before
    # outside the face area (its eye and mouth holes, the neck) the whole head shows its
    # parts; on it only the seams change (vertex normals shared with the parts): 47 of 3434
    # pixels when measured
    differs = np.abs(face.image - whole.image).sum(-1) > 1e-4
    assert differs[~face.mask].sum() > 100 and differs[face.mask].mean() < 0.03


def test_only_known_heads():
    from mi_face.data.head import whole_head

    with pytest.raises(ConfigError, match="ict model only"):
        whole_head("builtin", None)
