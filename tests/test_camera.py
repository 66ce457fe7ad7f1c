import numpy as np
import pytest

from mi_face.camera import VIEW_FROM_OPENCV, Camera, pose_to_camera
from mi_face.errors import ConfigError


def test_from_fov_and_projection():
    cam = Camera.from_fov(240, 200, fov_y_deg=30)
    assert cam.cx == 120 and cam.cy == 100
    uv = cam.project(np.array([[0, 0, 500.0], [10, -20, 500.0]]))
    assert np.allclose(uv[0], [120, 100])
    assert uv[1, 0] > 120 and uv[1, 1] < 100  # +x right, -y up in OpenCV


def test_bad_intrinsics():
    with pytest.raises(ConfigError):
        Camera(0, 10, 1, 1, 0, 0)
    with pytest.raises(ConfigError):
        Camera(10, 10, -1, 1, 5, 5)
    with pytest.raises(ConfigError):
        Camera.from_fov(10, 10, 0.0)
    with pytest.raises(ConfigError, match="square"):
        Camera(10, 10, 5, 6, 5, 5).mitsuba_sensor()


@pytest.mark.parametrize("cx, cy", [(64.0, 48.0), (70.5, 41.0)])
def test_mitsuba_rays_match_projection(cx, cy):
    """A ray through pixel coordinate (u, v) passes exactly through the points projecting there."""
    from mi_face.backend import mi

    cam = Camera(128, 96, 110.0, 110.0, cx, cy)
    sensor = mi.load_dict(cam.mitsuba_sensor(spp=1))
    rng = np.random.default_rng(0)
    P = np.column_stack([rng.uniform(-80, 80, 20), rng.uniform(-60, 60, 20),
                         rng.uniform(300, 900, 20)])
    uv = cam.project(P)
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(uv[:, 0] / 128, uv[:, 1] / 96),
                               mi.Point2f(0.5, 0.5))
    o, d = np.array(ray.o).T, np.array(ray.d).T
    target = P @ VIEW_FROM_OPENCV.T
    t = np.einsum("ij,ij->i", target - o, d)
    closest = o + t[:, None] * d
    assert np.abs(closest - target).max() < 1e-3 * np.linalg.norm(target, axis=1).max() * 1e-1


def test_projected_vertices_land_where_mitsuba_sees_them(builtin):
    """Ray-cast the rendered face at projected landmark pixels: hits are those vertices."""
    from mi_face.backend import mi
    from mi_face.integrators import path

    code = builtin.layout().default()
    code.rotation = np.radians([5.0, 20.0, -3.0])
    cam = Camera.from_fov(200, 200, 25)
    scene = mi.load_dict(path.face_scene(builtin, code, cam, spp=1))
    V, _, _ = path.face_geometry(builtin, code)
    front = [19, 24, 27, 30, 33, 36, 39, 42, 45, 48, 51, 57]  # visible at this pose
    uv = cam.project(V[builtin.landmarks[front]])
    sensor = scene.sensors()[0]
    ray, _ = sensor.sample_ray(0.0, 0.5, mi.Point2f(uv[:, 0] / 200, uv[:, 1] / 200),
                               mi.Point2f(0.5, 0.5))
    si = scene.ray_intersect(ray)
    hit = np.array(si.p).T @ VIEW_FROM_OPENCV.T  # back to OpenCV camera frame
    assert np.all(np.array(si.is_valid()))
    assert np.abs(hit - V[builtin.landmarks[front]]).max() < 0.05  # mm


def test_pose_to_camera_frontal():
    R, t = pose_to_camera(np.zeros(3), [0, 0, 600])
    assert np.allclose(R @ [0, 0, 1], [0, 0, -1])  # the face looks at the camera
    assert np.allclose(R @ [0, 1, 0], [0, -1, 0])  # model up is image up
