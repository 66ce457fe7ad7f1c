import numpy as np

from mi_face import lighting
from mi_face.camera import Camera
from mi_face.integrators import path


def test_path_traced_sphere_matches_sh_lambertian():
    """rho * E(n) / pi, docs/conventions.md: Mitsuba agrees within Monte Carlo noise."""
    import trimesh

    from mi_face.geometry import vertex_normals

    sphere = trimesh.creation.icosphere(subdivisions=5, radius=50.0)
    V = np.asarray(sphere.vertices) + [0, 0, 400.0]  # OpenCV camera frame
    F = np.asarray(sphere.faces)
    F = F[:, ::-1] if np.mean(np.einsum("ij,ij->i", vertex_normals(V, F), V - [0, 0, 400])) < 0 \
        else F
    N = vertex_normals(V, F)
    rho = np.array([0.6, 0.5, 0.4])
    gamma = np.zeros((3, 9))
    gamma[:, 0], gamma[:, 2], gamma[:, 1] = 3.0, 0.8, 0.4  # light from the camera and above
    env = path.Environment.from_gamma(gamma, 64, 128)
    assert np.all(env.clamped_share == 0)
    cam = Camera.from_fov(64, 64, 20)
    scene = path.scene_dict(cam, env, {"s": path.mesh(V, F, np.tile(rho, (len(V), 1)), N)},
                            spp=256, max_depth=2)
    img = path.render(scene)
    # Expected radiance at each pixel from the analytic sphere normal at the ray hit.
    from mi_face.backend import mi

    s = mi.load_dict(scene)
    j, i = np.meshgrid(np.arange(64) + 0.5, np.arange(64) + 0.5)
    ray, _ = s.sensors()[0].sample_ray(0.0, 0.5, mi.Point2f(j.ravel() / 64, i.ravel() / 64),
                                       mi.Point2f(0.5, 0.5))
    si = s.ray_intersect(ray)
    ok = np.array(si.is_valid())
    p = np.array(si.p).T  # view frame
    n_view = (p - np.array([0, 0, -400.0])) / 50.0
    expect = rho * lighting.shading(gamma, n_view)
    got = img.reshape(-1, 3)
    inner = ok & (n_view[:, 2] > 0.3)
    ratio = got[inner].sum(0) / expect[inner].sum(0)
    assert np.allclose(ratio, 1.0, atol=0.01), ratio
