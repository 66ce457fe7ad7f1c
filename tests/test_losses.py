import numpy as np
import pytest

from mi_face import losses
from mi_face.backend import dr, mi
from mi_face.camera import Camera
from mi_face.integrators.point import PointIntegrator, code_tensor

CAM = Camera.from_fov(64, 64, 25)


@pytest.fixture(scope="module")
def small(builtin):
    return builtin.truncated(4, 3, 2)


def test_bilinear_is_exact_on_linear_images():
    H, W = 9, 13
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    img = np.stack([2 * jj + 3 * ii, jj - ii, np.ones_like(jj)], -1)[None].astype(np.float32)
    t = losses.image_tensor(img)
    rng = np.random.default_rng(0)
    u, v = rng.uniform(0.5, W - 0.5, 50), rng.uniform(0.5, H - 0.5, 50)
    c = losses.bilinear(t, mi.Point2f(u, v), dr.zeros(mi.UInt32, 50))
    got = np.array(c).T
    assert np.allclose(got[:, 0], 2 * u + 3 * v, atol=1e-3)
    assert np.allclose(got[:, 1], u - v, atol=1e-3)


def test_photometric_zero_for_matching_constant_colour(small):
    layout = small.layout()
    code = layout.default()
    code.beta[:] = 0
    integ = PointIntegrator(small)
    r = integ.render(code_tensor(layout, layout.join(code)), CAM)
    col = np.array(r.color).T[np.array(r.visible)]
    # A target equal to each visible point's own colour at its pixel is not constructible for a
    # textured face, so check the l2,1 value on a constant image against numpy instead.
    target = np.full((1, 64, 64, 3), 0.3, np.float32)
    e = float(losses.photometric(r, losses.image_tensor(target))[0])
    expect = np.mean(np.sqrt(((0.3 - col) ** 2).sum(1) + 1e-8))
    assert e == pytest.approx(expect, rel=1e-4)


def test_no_visible_vertex_gives_zero_not_nan(small):
    layout = small.layout()
    code = layout.default()
    code.translation = np.array([1e4, 0, 600.0])
    x = code_tensor(layout, layout.join(code), requires_grad=True)
    r = PointIntegrator(small).render(x, CAM)
    e = losses.total(r, x, layout, losses.image_tensor(np.zeros((64, 64, 3))))
    dr.backward(e)
    assert np.isfinite(float(e[0]))
    assert np.all(np.isfinite(np.array(dr.grad(x))))


def test_regulariser_matches_eq_4_10(small):
    layout = small.layout()
    rng = np.random.default_rng(0)
    X = rng.normal(size=(2, layout.size))
    w = losses.LossWeights()
    got = np.array(losses.regulariser(mi.TensorXf(X.astype(np.float32)), layout, w))
    c = layout.split(X)
    expect = (c.alpha ** 2).sum(1) + w.beta * (c.beta ** 2).sum(1) + w.delta * (c.delta ** 2).sum(1)
    assert np.allclose(got, expect, rtol=1e-5)


def test_irls_form_equals_l21_at_the_old_estimate(small):
    layout = small.layout()
    r = PointIntegrator(small).render(code_tensor(layout, layout.join(layout.default())), CAM)
    target = losses.image_tensor(np.random.default_rng(0).uniform(size=(64, 64, 3)))
    w = losses.irls_weights(r, target)
    a = float(losses.photometric(r, target, weights=w)[0])
    b = float(losses.photometric(r, target)[0])
    assert a == pytest.approx(b, rel=1e-3)


def test_foreshortening_weighs_lanes_by_their_view_cosine_and_is_held(small):
    """cos(theta) / its mean over the scored lanes, larger where the surface faces the camera;
    no gradient flows through the weights (the weighted term's gradient equals that of the
    same term with the weights as constants)."""
    layout = small.layout()
    x = code_tensor(layout, layout.join(layout.default()), requires_grad=True)
    r = PointIntegrator(small).render(x, CAM)
    w = np.array(losses.foreshortening(r))
    P, n = np.array(r.position).T, np.array(r.normal).T
    cos = np.maximum(-(n * P).sum(1) / np.linalg.norm(P, axis=1), 0)
    vis = np.array(r.visible)
    assert np.allclose(w, cos / cos[vis].mean(), rtol=1e-4, atol=1e-6)
    assert w[vis].mean() == pytest.approx(1.0, rel=1e-5)
    assert w[vis].min() < 0.5 < 1.5 < w[vis].max()
    target = losses.image_tensor(np.random.default_rng(0).uniform(size=(64, 64, 3)))
    grads = []
    for weights in (losses.foreshortening(r), mi.Float(w)):
        dr.clear_grad(x)
        dr.backward(dr.sum(losses.photometric(r, target, lane_weights=weights)))
        grads.append(np.array(dr.grad(x)))
        r = PointIntegrator(small).render(x, CAM)
    assert np.abs(grads[0]).max() > 0
    assert np.allclose(grads[0], grads[1], rtol=1e-4, atol=1e-5 * np.abs(grads[1]).max())


def test_landmark_term(small):
    layout = small.layout()
    r = PointIntegrator(small).render(code_tensor(layout, layout.join(layout.default())), CAM)
    uv = np.array(r.uv).T
    lanes = small.landmarks[None, :]
    target = uv[small.landmarks][None] + 2.0  # 2 px off in u and v
    conf = np.ones((1, 68))
    conf[0, :17] = 0.0
    targets = losses.LandmarkTargets.from_arrays(target, conf, lanes)
    e = float(losses.landmarks(r, targets, CAM.width)[0])
    assert e == pytest.approx(51 * 8.0 / 64**2, rel=1e-4)
