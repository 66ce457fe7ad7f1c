"""Visibility transfer (integrators/transfer.py): analytic cases and Monte-Carlo path tracing
(direct light only, so the face's shadows are the only difference from SH-Lambertian)."""

import numpy as np
import pytest
import trimesh

from mi_face.camera import Camera
from mi_face.integrators import path
from mi_face.integrators.transfer import Occlusion, OcclusionCaster
from mi_face.lighting import sh_basis_np

Y00, Y10 = 0.282095, 0.488603
FLIP = np.array([1, -1, -1])  # OpenCV <-> view frame


def sphere(radius=50.0, depth=500.0):
    # Off the optical axis: a ray through two vertices of the symmetric mesh at once can slip
    # between the triangles of the nearer one.
    s = trimesh.creation.icosphere(4, radius=radius)
    return np.asarray(s.vertices) + [3.1, -2.3, depth], np.asarray(s.faces), \
        np.asarray(s.vertex_normals)


def bowl(radius=50.0, depth=500.0):
    """The far half of a sphere seen from inside: a hemispherical bowl open to the camera,
    normals inward. From its bottom the open sky is a cone of half-angle 45 degrees."""
    s = trimesh.creation.icosphere(4, radius=radius)
    keep = s.triangles_center[:, 2] > 0
    V = np.asarray(s.vertices)
    return V + [0, 0, depth], s.faces[keep][:, ::-1], -V / np.linalg.norm(V, axis=1)[:, None]


def test_a_convex_surface_has_no_shadows_and_the_camera_sees_its_front():
    V, F, n = sphere()
    occ = OcclusionCaster(F, len(V)).occlusion(V, n)
    assert occ.correction.shape == (1, len(V), 3, 9)
    assert OcclusionCaster(F, len(V)).occlusion(V, n, shadows=False).correction is None
    assert occ.camera_visible.shape == (1, len(V))
    assert np.all(occ.correction == 0)
    # a convex surface cannot see itself: no bounce either
    bounced = OcclusionCaster(F, len(V)).occlusion(V, n, albedo=np.full_like(V, 0.5))
    assert np.all(bounced.correction == 0)
    facing = np.einsum("ij,ij->i", n, V / np.linalg.norm(V, axis=1)[:, None])
    clear = np.abs(facing) > 0.05  # away from the grazing silhouette
    assert np.array_equal(occ.camera_visible[0][clear], (facing < 0)[clear])


def test_the_bottom_of_a_bowl_sees_a_45_degree_cone():
    """T~_00 / Y00 = sin^2(45) and T~_10 / Y10 = 1 - cos^3(45) along the normal (analytic)."""
    V, F, n = bowl()
    occ = OcclusionCaster(F, len(V), rays=256).occlusion(V, n)
    i = np.argmax(V[:, 2])
    T = occ.correction[0, i, 1] + sh_basis_np(n[i] * FLIP)
    assert np.array_equal(occ.correction[0, i, 0], occ.correction[0, i, 2])  # grey shadows
    assert T[0] / Y00 == pytest.approx(0.5, abs=0.03)
    assert T[2] / Y10 == pytest.approx(1 - np.cos(np.pi / 4) ** 3, abs=0.03)
    # Only the lanes asked for are cast; the others keep the unoccluded model.
    ids = np.array([i])
    part = OcclusionCaster(F, len(V), rays=256).occlusion(V, n, vertex_ids=ids)
    assert np.allclose(part.correction[0, i], occ.correction[0, i])
    assert np.all(np.delete(part.correction[0], i, 0) == 0)
    assert np.delete(part.camera_visible[0], i).all()


def test_stacked_occlusions_keep_their_images():
    V, F, n = sphere()
    c = OcclusionCaster(F, len(V))
    a, b = c.occlusion(V, n), c.occlusion(V + [30, 0, 0], n)
    both = Occlusion.stack([a, b])
    assert both.camera_visible.shape == (2, len(V))
    assert not np.array_equal(both.camera_visible[0], both.camera_visible[1])


@pytest.mark.parametrize("shape,bounce", [(sphere, False), (bowl, False), (bowl, True)])
def test_transfer_shading_matches_path_tracing(shape, bounce):
    """rho sum_b gamma_cb (Y_b(n) + correction_cb) against Mitsuba's path tracer under an SH
    environment, at the vertices' pixels: direct light only (max_depth 2) for the shadows,
    one bounce more (max_depth 3) with the interreflection."""
    V, F, n = shape()
    cam = Camera.from_fov(160, 160, 16)
    gamma = np.zeros((3, 9))
    gamma[:, 0], gamma[:, 2], gamma[:, 3] = 2.0, 0.5, 0.3  # a key light from the camera side
    env = path.Environment.from_gamma(gamma, 128, 256)
    assert env.clamped_share.max() < 1e-3
    albedo = np.full_like(V, 0.6)
    img = path.render(path.scene_dict(cam, env, {"m": path.mesh(V, F, albedo, n)}, spp=1024,
                                      max_depth=3 if bounce else 2))
    occ = OcclusionCaster(F, len(V), rays=256).occlusion(
        V, n, albedo=albedo if bounce else None)
    T = sh_basis_np(n * FLIP)[:, None] + occ.correction[0]  # (N, 3, 9)
    predicted = 0.6 * np.einsum("ncb,cb->nc", T, gamma)
    uv = cam.project(V)
    px = np.floor(uv).astype(int)
    inside = (px >= 2).all(1) & (px < 158).all(1) & occ.camera_visible[0]
    # away from the rim and the silhouette, where a pixel mixes surfaces
    facing = -np.einsum("ij,ij->i", n, V / np.linalg.norm(V, axis=1)[:, None])
    sel = inside & (facing > 0.5)
    assert sel.sum() > 100
    seen = img[px[sel, 1], px[sel, 0]]
    rel = np.abs(seen - predicted[sel]).mean() / seen.mean()
    unshadowed = 0.6 * sh_basis_np(n * FLIP) @ gamma.T
    rel_without = np.abs(seen - unshadowed[sel]).mean() / seen.mean()
    assert rel < 0.03, rel
    if shape is bowl:  # the shadows matter there, and the transfer accounts for them
        assert rel_without > 3 * rel


def test_a_posed_mesh_gives_the_occlusion_of_its_camera_frame_copy(monkeypatch):
    """Positions in a mesh frame with to_camera = (R, t) give what the camera-frame mesh
    gives (camera visibility exactly away from the silhouette, the transfer within the
    quadrature noise of 256 rays), and a change of pose alone keeps the BVH."""
    from mi_face.geometry import euler_to_matrix

    V, F, n = bowl()
    R = euler_to_matrix(np.array([0.3, -0.5, 0.2]))
    t = np.array([20.0, -10.0, 40.0])
    Vm, nm = (V - t) @ R, n @ R  # the mesh frame: V = R Vm + t
    c = OcclusionCaster(F, len(V), rays=256)
    want = c.occlusion(V, n)
    builds = []
    update = type(c._mesh._params).update
    monkeypatch.setattr(type(c._mesh._params), "update", lambda self: (builds.append(1),
                                                                 update(self))[1])
    got = c.occlusion(Vm, nm, to_camera=(R, t))
    facing = -np.einsum("ij,ij->i", n, V / np.linalg.norm(V, axis=1)[:, None])
    clear = np.abs(facing) > 0.05
    assert np.array_equal(got.camera_visible[0][clear], want.camera_visible[0][clear])
    i = np.argmax(V[:, 2])  # the bottom of the bowl: its transfer is the analytic one
    assert np.abs(got.correction[0, i] - want.correction[0, i]).max() < 0.03
    assert np.abs(got.correction - want.correction).mean() < 0.01
    R2 = euler_to_matrix(np.array([0.25, -0.45, 0.2]))
    c.occlusion(Vm, nm, to_camera=(R2, t))
    assert len(builds) == 1  # the first posed call rebuilt (new positions), the second not
