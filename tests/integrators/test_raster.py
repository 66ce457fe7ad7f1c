"""The rasterized reference: geometry buffers, agreement with Mitsuba and the point
integrator, and finite-difference gradients inside triangles."""

import numpy as np
import pytest
from scipy import ndimage

from mi_face.backend import dr, mi
from mi_face.camera import Camera
from mi_face.integrators import path
from mi_face.integrators.point import code_tensor
from mi_face.integrators.raster import RasterIntegrator, pixel_rays

from .test_point import random_codes

CAM = Camera.from_fov(96, 96, 25)


@pytest.fixture(scope="module")
def raster(small):
    return RasterIntegrator(small)


def test_buffers_are_consistent(small, raster):
    X = random_codes(small, 2, seed=4)
    out = raster.render(code_tensor(small.layout(), X), CAM)
    assert out.image.shape == (2, 96, 96, 3) and out.mask.shape == (2, 96, 96)
    assert 0.1 < out.mask.mean() < 0.8
    assert np.all(out.triangle_id[~out.mask] == -1)
    b = out.barycentrics[out.mask]
    assert np.all(b > -1e-4) and np.allclose(b.sum(-1), 1, atol=1e-5)
    # The barycentric point of the hit triangle lies on the pixel ray at the stored depth.
    d_cv, _ = pixel_rays(CAM)
    d = np.array(d_cv).T.reshape(96, 96, 3)
    depth, normal = np.array(out.depth), np.array(out.normal)
    for bi in range(2):
        c = small.layout().split(X[bi])
        V, _, _ = path.face_geometry(small, c)
        m = out.mask[bi]
        P = np.einsum("pk,pkj->pj", out.barycentrics[bi][m],
                      V[small.triangles[out.triangle_id[bi][m]]])
        assert np.abs(P - depth[bi][m][:, None] * d[m]).max() < 1e-2  # mm
        assert np.allclose(np.linalg.norm(normal[bi][m], axis=-1), 1, atol=1e-4)
    assert np.abs(np.array(out.image)[0] - np.array(out.image)[1]).max() > 0


def test_matches_the_mitsuba_plugin_on_the_same_mesh(small, raster):
    """Raster and `sh_lambertian` on the Mitsuba face scene: same model, other code paths."""
    import mi_face.integrators.sh_plugin  # noqa: F401  (registers the plugin)

    x = random_codes(small, 1, seed=5)[0]
    c = small.layout().split(x)
    out = raster.render(code_tensor(small.layout(), x), CAM)
    scene = path.face_scene(small, c, CAM, spp=64, integrator={
        "type": "sh_lambertian", "hide_emitters": True,
        "radiance_sh": ",".join(map(str, path.gamma_to_radiance(c.gamma).ravel()))})
    ref = path.render(scene)
    inner = ndimage.binary_erosion(out.mask[0], iterations=2)
    img = np.array(out.image)[0]
    ratio = img[inner].mean(0) / ref[inner].mean(0)
    assert np.allclose(ratio, 1, atol=0.01), ratio
    assert np.median(np.abs(img[inner] - ref[inner])) < 0.01 * img[inner].mean()


def test_empty_frame_is_well_defined(small, raster):
    c = small.layout().default()
    c.translation = np.array([5000.0, 0.0, 600.0])
    out = raster.render(code_tensor(small.layout(), small.layout().join(c)), CAM)
    assert not out.mask.any() and np.all(np.array(out.image) == 0)


@pytest.mark.parametrize("part, h", [("alpha", 2e-2), ("delta", 2e-2), ("beta", 2e-2),
                                     ("rotation", 2e-4), ("translation", 0.05),
                                     ("gamma", 1e-2)])
def test_gradients_match_finite_differences_inside_triangles(small, raster, part, h):
    layout = small.layout()
    x0 = random_codes(small, 1, seed=6)
    rng = np.random.default_rng(1)
    base = raster.render(code_tensor(layout, x0), CAM)
    # Weights away from the silhouette and from self-occlusion edges (depth jumps, back
    # faces), where visibility does not change under the step.
    depth = np.array(base.depth)[0]
    jump = np.maximum(np.abs(np.diff(depth, axis=0, prepend=depth[:1])),
                      np.abs(np.diff(depth, axis=1, prepend=depth[:, :1]))) > 2.0
    dark = np.array(base.image)[0].sum(-1) <= 0
    inner = ndimage.binary_erosion(base.mask[0], iterations=3) & ~ndimage.binary_dilation(
        jump | dark, iterations=3)
    # Smooth weights: the functional averages over many pixels, so the kinks of piecewise
    # linear interpolation at triangle edges and float32 noise per pixel average out.
    i, j = np.mgrid[0:96, 0:96]
    phase = rng.uniform(0, 2 * np.pi, 4)
    wave = np.stack([1 + 0.5 * np.sin(j / 7 + phase[k]) * np.cos(i / 5 + phase[3])
                     for k in range(3)], -1)
    w = mi.TensorXf((wave * inner[..., None])[None].astype(np.float32))
    wd = mi.TensorXf((wave[..., 0] * inner)[None].astype(np.float32))

    def f(out):
        return dr.sum((w * out.image).array) + 1e-3 * dr.sum((wd * out.depth).array)

    s = layout.slices()[part]
    d = np.zeros(layout.size)
    d[s] = rng.normal(size=s.stop - s.start)
    x = code_tensor(layout, x0, requires_grad=True)
    dr.backward(f(raster.render(x, CAM)))
    ad = float(np.asarray(dr.grad(x)).ravel() @ d)
    def f64(out):  # the same functional summed in float64: a float32 sum of the thousands
        # of pixels rounds by a few units of 1e-4, as large as a small gradient times 2 h
        return float((wave * inner[..., None] * np.array(out.image)[0]).sum()
                     + 1e-3 * (wave[..., 0] * inner * np.array(out.depth)[0]).sum())

    fp = f64(raster.render(code_tensor(layout, x0 + h * d), CAM))
    fm = f64(raster.render(code_tensor(layout, x0 - h * d), CAM))
    fd = (fp - fm) / (2 * h)
    assert ad == pytest.approx(fd, rel=3e-2, abs=1e-3 * max(1.0, abs(fd))), (ad, fd)


@pytest.mark.parametrize("kind", ["point", "raster"])
def test_a_fitted_face_renders_its_own_vertices_and_albedo(small, kind):
    """render_fitted (the model's cached decoders with the vertices and albedo swapped in)
    gives the image of a rigid model made of those vertices and that albedo."""
    from mi_face.integrators.render import decoders, render_fitted, render_image
    from mi_face.model.face_model import FaceModel

    x = random_codes(small, 1, seed=6)[0]
    c = small.layout().split(x)
    V = small.shape(c.alpha, c.delta)
    V = V + 2.0 * small.vertex_normals(V) * np.sin(V[:, :1] / 7.0)  # no code reaches it
    albedo = np.clip(small.albedo(c.beta) * [1.2, 0.8, 1.0], 0, 1)
    rigid = FaceModel.rigid(small.name, V, small.triangles, albedo)
    rc = rigid.layout().default()
    rc.rotation, rc.translation, rc.gamma = c.rotation, c.translation, c.gamma
    want = render_image(rigid, rc, CAM, kind)
    got = render_fitted(small, x, V, CAM, kind, albedo)
    assert np.abs(got - want).max() < 1e-4 * want.max()
    assert np.abs(render_fitted(small, x, small.shape(c.alpha, c.delta), CAM, kind)
                  - got).max() > 0.05 * want.max()
    assert decoders(small) is decoders(small)  # built once per model


def test_a_render_and_a_visibility_query_of_the_same_pose_share_one_bvh(small, monkeypatch):
    """The render's BVH serves a vertex-visibility query of the same vertices posed in numpy
    (float rounding apart); a moved mesh rebuilds it and answers as a fresh integrator does."""
    raster = RasterIntegrator(small)
    X = random_codes(small, 1, seed=5)
    raster.render(code_tensor(small.layout(), X), CAM)
    V, _, _ = path.face_geometry(small, small.layout().split(X[0]))
    moved = V + np.array([0.0, 0.0, 300.0])  # pushed back: a new BVH, its own answer
    expected = RasterIntegrator(small).vertex_visibility(moved)
    updates = []
    real = type(raster._mesh._params).update
    monkeypatch.setattr(type(raster._mesh._params), "update",
                        lambda self, *a, **k: updates.append(1) or real(self, *a, **k))
    seen = raster.vertex_visibility(V)
    assert updates == [] and 0.2 < seen.mean() < 0.9
    assert np.array_equal(raster.vertex_visibility(moved), expected)
    assert updates == [1]
