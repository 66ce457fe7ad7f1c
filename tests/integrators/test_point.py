"""The point integrator against an independent numpy implementation, and its gradients."""

import numpy as np
import pytest

from mi_face import geometry, lighting
from mi_face.backend import dr, mi
from mi_face.camera import Camera, pose_to_camera
from mi_face.integrators.device_model import (
    DeviceModel,
    vertex_face_corners,
    vertex_face_incidence,
)
from mi_face.integrators.point import PointIntegrator, code_tensor, sample_vertices, splat

CAM = Camera.from_fov(200, 200, 25)


@pytest.fixture(scope="module")
def integrator(small):
    return PointIntegrator(small)


def random_codes(model, B, seed=0):
    rng = np.random.default_rng(seed)
    layout = model.layout()
    out = []
    for _ in range(B):
        c = layout.default()
        c.alpha, c.delta, c.beta = rng.normal(size=model.n_id), rng.uniform(
            0, 0.8, model.n_exp), rng.normal(size=model.n_alb)
        c.rotation = rng.uniform(-0.5, 0.5, 3)
        c.translation = np.array([rng.uniform(-20, 20), rng.uniform(-20, 20), 600.0])
        c.gamma = 0.4 * rng.normal(size=(3, 9))
        c.gamma[:, 0] += 3.0
        out.append(layout.join(c))
    return np.stack(out)


def numpy_reference(model, x):
    c = model.layout().split(x)
    V = model.shape(c.alpha, c.delta)
    N = geometry.vertex_normals(V, model.triangles)
    R, t = pose_to_camera(c.rotation, c.translation)
    P, Nc = V @ R.T + t, N @ R.T
    uv = CAM.project(P)
    n_view = N @ geometry.euler_to_matrix(c.rotation).T
    color = model.albedo(c.beta) * lighting.shading(c.gamma, n_view)
    inside = (uv[:, 0] >= 0) & (uv[:, 0] < CAM.width) & (uv[:, 1] >= 0) & (uv[:, 1] < CAM.height)
    visible = (np.einsum("ij,ij->i", Nc, P) < 0) & inside
    return uv, color, visible, P


def unpack(r):
    B, S = r.batch, r.per_image
    return (np.array(r.uv).T.reshape(B, S, 2), np.array(r.color).T.reshape(B, S, 3),
            np.array(r.visible).reshape(B, S))


def test_incidence_table():
    F = np.array([[0, 1, 2], [0, 2, 3]])
    t = vertex_face_incidence(F, 5)
    assert t.shape == (5, 2)
    assert sorted(t[0]) == [0, 1] and t[1].tolist() == [0, -1] and t[4].tolist() == [-1, -1]


def test_corner_table_gives_each_face_in_winding_order(small):
    F = np.asarray(small.triangles)
    inc = vertex_face_incidence(F, small.n_vertices)
    corners = vertex_face_corners(F, inc)
    assert ((corners < 0) == (inc < 0)[..., None]).all()
    v, j = np.nonzero(inc >= 0)
    a, b = corners[v, j, 0], corners[v, j, 1]
    tri = F[inc[v, j]]
    # (v, a, b) is a cyclic shift of the face's own corner order.
    shifts = [np.roll(tri, -k, axis=1) for k in range(3)]
    assert np.any([(s == np.stack([v, a, b], 1)).all(1) for s in shifts], axis=0).all()


def test_matches_numpy_reference_batched(small, integrator):
    X = random_codes(small, 3)
    uv, col, vis = unpack(integrator.render(code_tensor(small.layout(), X), CAM))
    for b in range(3):
        uv_r, col_r, vis_r, _ = numpy_reference(small, X[b])
        assert np.abs(uv[b] - uv_r).max() < 1e-3  # px
        assert np.abs(col[b] - col_r).max() < 1e-4
        # Visibility may differ only where n.v is at float32 round-off.
        assert (vis[b] != vis_r).sum() <= 2
        assert vis_r.sum() > 0.3 * small.n_vertices


def test_sampled_lanes_equal_full_lanes(small, integrator):
    X = random_codes(small, 2, seed=1)
    x = code_tensor(small.layout(), X)
    uv, col, vis = unpack(integrator.render(x, CAM))
    ids = sample_vertices(np.arange(small.n_vertices), 2, 300, np.random.default_rng(0))
    uv_s, col_s, vis_s = unpack(integrator.render(x, CAM, ids))
    rows = np.arange(2)[:, None]
    assert np.allclose(uv_s, uv[rows, ids], atol=1e-4)
    assert np.allclose(col_s, col[rows, ids], atol=1e-5)
    assert np.array_equal(vis_s, vis[rows, ids])


def test_external_vertices_render_like_the_linear_shape(small, integrator):
    """`vertices=` (a non-linear shape model's output) replaces A_s + E alpha exactly."""
    X = random_codes(small, 2, seed=2)
    x = code_tensor(small.layout(), X)
    V = np.concatenate([small.shape(*(lambda c: (c.alpha, c.delta))(small.layout().split(r)))
                        .ravel() for r in X]).astype(np.float32)
    ref = unpack(integrator.render(x, CAM))
    got = unpack(integrator.render(x, CAM, vertices=mi.Float(V)))
    for a, b in zip(ref, got, strict=True):
        assert np.allclose(a, b, atol=1e-3)
    one = unpack(integrator.render(x[:1], CAM, vertices=mi.Float(V[: V.size // 2])))
    assert np.allclose(one[0][0], ref[0][0], atol=1e-3)
    with pytest.raises(ValueError, match="positions"):
        integrator.render(x, CAM, vertices=mi.Float(V[:10]))


def test_offsets_move_the_shape_and_the_albedo_of_each_image(small, integrator):
    """`vertex_offset` / `albedo_offset` (the multi-level model's correctives) add to the
    linear shape and albedo per image: as the shape given whole, and albedo + offset."""
    X = random_codes(small, 2, seed=4)
    x = code_tensor(small.layout(), X)
    rng = np.random.default_rng(5)
    N = small.n_vertices
    dV = rng.normal(scale=0.5, size=(2, N, 3)).astype(np.float32)
    dR = rng.normal(scale=0.05, size=(2, N, 3)).astype(np.float32)
    V = np.stack([small.shape(c.alpha, c.delta) for c in map(small.layout().split, X)]) + dV
    moved = integrator.render(x, CAM, vertex_offset=mi.Float(dV.ravel()),
                              albedo_offset=mi.Float(dR.ravel()))
    whole = integrator.render(x, CAM, vertices=mi.Float(V.astype(np.float32).ravel()))
    assert np.allclose(np.array(moved.uv), np.array(whole.uv), atol=1e-3)
    albedo = np.stack([small.albedo(c.beta) for c in map(small.layout().split, X)]) + dR
    assert np.allclose(np.array(moved.albedo).T, albedo.reshape(-1, 3), atol=1e-5)
    with pytest.raises(ValueError, match="vertex_offset"):
        integrator.render(x, CAM, vertex_offset=mi.Float(dV.ravel()[:30]))


def test_sampling_is_fresh_per_image_and_without_replacement():
    ids = sample_vertices(np.arange(1000), 4, 100, np.random.default_rng(0))
    assert ids.shape == (4, 100)
    assert all(len(set(r)) == 100 for r in ids)
    assert len({tuple(sorted(r)) for r in ids}) == 4


def _fd_check(integrator, model, x0, part, h, seed=0, dm_grad=None):
    """Directional derivative of a fixed random functional of (u, c) by AD vs central FD."""
    layout = model.layout()
    rng = np.random.default_rng(seed)
    s = layout.slices()[part]
    d = np.zeros(layout.size)
    d[s] = rng.normal(size=s.stop - s.start)
    base = integrator.render(code_tensor(layout, x0), CAM)
    mask = np.array(base.visible)
    w_uv = rng.normal(size=(2, len(mask))).astype(np.float32) * mask
    w_c = rng.normal(size=(3, len(mask))).astype(np.float32) * mask * 100.0

    def f(r):
        return dr.sum(dr.dot(r.uv, mi.Point2f(w_uv)) + dr.dot(r.color, mi.Color3f(w_c)))

    x = code_tensor(layout, x0, requires_grad=True)
    dr.backward(f(integrator.render(x, CAM)))
    ad = float(np.asarray(dr.grad(x)).ravel() @ d)
    fp = float(f(integrator.render(code_tensor(layout, x0 + h * d), CAM))[0])
    fm = float(f(integrator.render(code_tensor(layout, x0 - h * d), CAM))[0])
    fd = (fp - fm) / (2 * h)
    return ad, fd


@pytest.mark.parametrize("part, h", [("alpha", 1e-2), ("delta", 1e-2), ("beta", 1e-2),
                                     ("rotation", 1e-3), ("translation", 0.5),
                                     ("gamma", 1e-2)])
def test_gradients_match_finite_differences(small, integrator, part, h):
    x0 = random_codes(small, 1, seed=2)
    ad, fd = _fd_check(integrator, small, x0, part, h)
    assert ad == pytest.approx(fd, rel=2e-2, abs=1e-3 * max(1.0, abs(fd))), (ad, fd)


def test_gradients_with_respect_to_the_bases(small):
    dm = DeviceModel(small, requires_grad=True)
    integ = PointIntegrator(small, dm)
    layout = small.layout()
    x0 = random_codes(small, 1, seed=3)
    rng = np.random.default_rng(0)
    base = integ.render(code_tensor(layout, x0), CAM)
    w = rng.normal(size=(2, small.n_vertices)).astype(np.float32) * np.array(base.visible)

    def f(r):
        return dr.sum(dr.dot(r.uv, mi.Point2f(w)))

    dr.backward(f(integ.render(code_tensor(layout, x0), CAM)))
    g = np.array(dr.grad(dm.shape_basis)).ravel()
    D = rng.normal(size=g.shape).astype(np.float32)
    ad = float(g @ D)
    E0 = np.array(dm.shape_basis)
    h = 1e-2
    vals = []
    for sgn in (1, -1):
        dm.shape_basis = mi.TensorXf((E0.ravel() + sgn * h * D).reshape(E0.shape))
        vals.append(float(f(integ.render(code_tensor(layout, x0), CAM))[0]))
    dm.shape_basis = mi.TensorXf(E0)
    fd = (vals[0] - vals[1]) / (2 * h)
    assert ad == pytest.approx(fd, rel=2e-2), (ad, fd)


def test_backfacing_and_offscreen_points_are_invisible(small, integrator):
    layout = small.layout()
    c = layout.default()
    c.rotation = np.array([0.0, np.pi, 0.0])  # the back of the mask faces the camera
    _, _, vis = unpack(integrator.render(code_tensor(layout, layout.join(c)), CAM))
    frontal = unpack(integrator.render(code_tensor(layout, layout.join(layout.default())),
                                       CAM))[2]
    assert vis.sum() < 0.6 * frontal.sum()
    c = layout.default()
    c.translation = np.array([5000.0, 0.0, 600.0])  # far outside the image
    _, _, vis = unpack(integrator.render(code_tensor(layout, layout.join(c)), CAM))
    assert vis.sum() == 0


def test_splat_preview(small, integrator):
    r = integrator.render(code_tensor(small.layout(), random_codes(small, 2)), CAM)
    img = splat(r, CAM)
    assert img.shape == (2, 200, 200, 3)
    covered = (img.sum(-1) > 0).mean()
    assert 0.05 < covered < 0.9


_REPEAT_CHECK = """
import numpy as np
from mi_face.backend import dr
from mi_face.model.builtin import builtin_model
from mi_face.integrators.point import PointIntegrator, code_tensor, sample_vertices
from tests.integrators.test_point import CAM, random_codes
small = builtin_model().truncated(6, 4, 3)
integ = PointIntegrator(small)
layout = small.layout()
x0 = random_codes(small, 2, seed=2)
ids = sample_vertices(np.arange(small.n_vertices), 2, 500, np.random.default_rng(1))
def grad():
    x = code_tensor(layout, x0, requires_grad=True)
    r = integ.render(x, CAM, ids)
    dr.backward(dr.sum(r.uv.x + 2 * r.uv.y + 100 * (r.color.x - r.color.z)))
    return np.array(dr.grad(x))
threads = max(2, dr.thread_count())
dr.set_thread_count(1)
ref = grad()
dr.set_thread_count(threads)
bad = sum(not np.allclose(grad(), ref, rtol=1e-4, atol=1e-4 * np.abs(ref).max())
          for _ in range(8))
print("BAD", bad)
"""


def test_repeated_backward_passes_on_all_threads_agree_with_one_thread():
    """Regression: gathers from a tensor slice of the code lost whole adjoints on >1 thread.

    Runs in a child process: changing Dr.Jit's thread count in the test process disturbed
    frozen functions recorded later by other tests (drjit 1.5)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    r = subprocess.run([sys.executable, "-c", _REPEAT_CHECK], capture_output=True, text=True,
                       cwd=root, timeout=300, env={**os.environ, "PYTHONPATH": str(root)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert "BAD 0" in r.stdout, r.stdout


def test_vertex_geometry_gives_positions_and_one_ring_normals(small):
    """vertex_geometry's positions and (normalised) one-ring normals against numpy's, sparse
    and dense lanes, V shared by the images or one row per image."""
    from mi_face.integrators.point import vertex_geometry

    dm = DeviceModel(small)
    lay = small.layout()
    X = random_codes(small, 3, seed=4)
    Vs = [small.shape(lay.split(x).alpha, lay.split(x).delta) for x in X]
    cases = [(ids, rows) for ids in (np.arange(0, small.n_vertices, 7),
                                    np.arange(small.n_vertices)) for rows in (1, 3)]
    for ids, rows in cases:
        S = len(ids)
        b = dr.arange(mi.UInt32, 3 * S) // S
        V = np.concatenate([Vs[k].ravel() for k in range(rows)])
        v, m = vertex_geometry(mi.Float(V), mi.UInt32(np.tile(ids, 3).astype(np.uint32)), b,
                               dm.incidence, dm.corners, dm.triangles, 3, S,
                               dm.max_valence, 0 if rows == 1 else Vs[0].size)
        for k in range(3):
            Vb = Vs[k if rows == 3 else 0]
            got_v = np.array(v).T.reshape(3, S, 3)[k]
            got_n = np.array(m).T.reshape(3, S, 3)[k]
            got_n /= np.linalg.norm(got_n, axis=1, keepdims=True)
            assert np.allclose(got_v, Vb[ids], atol=2e-4)
            assert np.allclose(got_n, small.vertex_normals(Vb)[ids], atol=2e-4)


def test_another_camera_runs_the_same_kernels(small):
    """The intrinsics are opaque kernel inputs: a photo with another focal length (or
    principal point) reuses the compiled kernels instead of compiling the fit's anew."""
    x = code_tensor(small.layout(), small.layout().join(small.layout().default())[None])
    integrator = PointIntegrator(small)

    def kernels(camera) -> set:
        dr.kernel_history()  # clear
        r = integrator.render(x, camera)
        dr.eval(r.uv, r.color)
        return {k["hash"] for k in dr.kernel_history() if k["type"] == dr.KernelType.JIT}

    dr.set_flag(dr.JitFlag.KernelHistory, True)
    try:
        a = kernels(Camera.from_fov(96, 96, 25))
        b = kernels(Camera(96, 96, 150.0, 152.0, 47.0, 49.5))
    finally:
        dr.set_flag(dr.JitFlag.KernelHistory, False)
    assert a and a == b
