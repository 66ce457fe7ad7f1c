"""The torch-facing MoFA decoder (dr.wrap) against the pure-torch reference and finite
differences, and the encoders' initialisation."""

import numpy as np
import pytest
import torch

from mi_face.camera import Camera
from mi_face.losses import LossWeights
from mi_face.nets.decoder import CameraVisibility, MoFADecoder
from mi_face.nets.encoders import PART_LR, Encoder
from mi_face.nets.torch_decoder import TorchDecoder

CAM = Camera.from_fov(64, 64, 25)


def codes(model, B, seed=0):
    rng = np.random.default_rng(seed)
    lay = model.layout()
    X = np.stack([lay.join(lay.default()) for _ in range(B)]).astype(np.float32)
    s = lay.slices()
    X[:, s["alpha"]] = rng.normal(size=(B, model.n_id)) * 0.5
    X[:, s["rotation"]] = rng.uniform(-0.3, 0.3, (B, 3))
    X[:, s["gamma"].start] += 0.5
    return X


def turned(model, yaw: float) -> np.ndarray:
    """One code of `codes` turned by `yaw` radians: the nose hides part of the far cheek."""
    X = codes(model, 1, seed=5)
    X[0, model.layout().slices()["rotation"]] = (0.0, yaw, 0.0)
    return X


def test_matches_the_pure_torch_reference(small):
    X = codes(small, 2)
    X[1, small.layout().slices()["translation"].start] = 40.0  # partly outside the frame
    img = torch.from_numpy(np.random.default_rng(1).uniform(0, 1, (2, 64, 64, 3)).astype(
        np.float32))
    dec = MoFADecoder(small, CAM)
    x = torch.from_numpy(X).requires_grad_(True)
    e = dec(x, img)
    e.sum().backward()
    ref = TorchDecoder(small, CAM)
    x2 = torch.from_numpy(X).requires_grad_(True)
    ids = dec.sampler.draw(2).vertex_ids.copy()
    r = ref.loss(x2, img.permute(0, 3, 1, 2).contiguous(), ids, off_frame=True)
    r.backward()
    assert float(e.sum().detach()) == pytest.approx(float(r.detach()), rel=1e-5)
    assert torch.allclose(x.grad, x2.grad, rtol=1e-3, atol=1e-5 * float(x2.grad.abs().max()))


@pytest.mark.parametrize("visibility, foreshortening", [(False, False), (True, False),
                                                        (False, True)])
def test_gradient_matches_finite_differences(small, visibility, foreshortening):
    """Albedo and light gradients against central differences; with camera visibility (held
    constant) on a turned face, whose energy changes once its hidden lanes leave the
    photometric term; with the foreshortening weights (held: albedo and light do not move
    them)."""
    X = (turned(small, 0.9) if visibility else codes(small, 1, seed=3)).astype(np.float64)
    img = torch.from_numpy(np.random.default_rng(2).uniform(0, 1, (1, 64, 64, 3)).astype(
        np.float32))
    dec = MoFADecoder(small, CAM, LossWeights(reg=1e-2), visibility=visibility,
                      foreshortening=foreshortening)
    x = torch.from_numpy(X.astype(np.float32)).requires_grad_(True)
    e = dec(x, img)
    e.sum().backward()
    if visibility or foreshortening:
        plain = MoFADecoder(small, CAM, LossWeights(reg=1e-2))
        assert float(e.detach()) != pytest.approx(float(plain(x.detach(), img)), rel=1e-3)
    # Albedo and light: geometry steps change the visible set (and |V|), a discontinuity for
    # finite differences; the geometric gradients are checked in tests/integrators.
    s = small.layout().slices()
    d = np.zeros(X.shape)
    for part in ("beta", "gamma"):
        d[:, s[part]] = np.random.default_rng(4).normal(size=(1, s[part].stop - s[part].start))
    h = 1e-2
    fp = float(dec(torch.from_numpy((X + h * d).astype(np.float32)), img).sum())
    fm = float(dec(torch.from_numpy((X - h * d).astype(np.float32)), img).sum())
    assert float((x.grad.numpy() * d).sum()) == pytest.approx((fp - fm) / (2 * h), rel=3e-2)


def test_sampling_and_landmarks_are_finite(small):
    X = codes(small, 3)
    img = torch.rand(3, 64, 64, 3)
    dec = MoFADecoder(small, CAM, LossWeights(land=1.0), samples=200)
    lm = torch.rand(3, 68, 2) * 64
    x = torch.from_numpy(X).requires_grad_(True)
    e = dec(x, img, lm, torch.ones(3, 68))
    e.sum().backward()
    assert e.shape == (3,) and torch.isfinite(e).all() and torch.isfinite(x.grad).all()
    # Nothing in view: the energy is the prior alone, no NaN.
    far = X.copy()
    far[:, small.layout().slices()["translation"].start] = 1e5
    e = dec(torch.from_numpy(far), img)
    assert torch.isfinite(e).all()


@pytest.mark.parametrize("backbone", ["alexnet", "resnet18"])
def test_encoder_starts_at_the_mean_code(small, backbone):
    lay = small.layout()
    mean = lay.join(lay.default())
    enc = Encoder(lay, mean, backbone, width=8)
    out = enc(torch.rand(2, 3, 96, 96))
    assert out.shape == (2, lay.size)
    assert np.allclose(out.detach().numpy(), mean[None], atol=1e-6)
    groups = {g["name"]: g["lr"] for g in enc.param_groups(0.1)}
    assert groups["translation_z"] == pytest.approx(0.1 * PART_LR["translation_z"])
    assert groups["backbone"] == 0.1
    groups = {g["name"]: g["lr"] for g in enc.param_groups(0.1, {"translation_z": 0.5})}
    assert groups["translation_z"] == pytest.approx(0.05) and groups["alpha"] == 0.1


def test_encoder_grid_and_input_size(small):
    lay = small.layout()
    mean = lay.join(lay.default())
    torch.manual_seed(0)
    enc = Encoder(lay, mean, "resnet18", width=8, grid=4, input_size=48)
    assert enc.backbone.out_features == 8 * 8 * 16
    assert Encoder(lay, mean, "resnet18", width=8, grid=1).backbone.out_features == 8 * 8
    for lin in enc.head.parts.values():  # a head that reads its features
        torch.nn.init.normal_(lin.weight, std=0.1)
    enc.eval()
    x = torch.rand(2, 3, 96, 96)
    # Larger images are area-averaged to input_size first; smaller ones pass as they are.
    half = torch.nn.functional.avg_pool2d(x, 2)
    assert torch.allclose(enc(x), enc(half), atol=1e-5)
    small_in = torch.rand(1, 3, 40, 40)
    assert enc(small_in).shape == (1, lay.size)


def test_inward_clamp_lets_gradients_back_into_range():
    from mi_face.nets.encoders import InwardClamp

    x = torch.tensor([-0.5, -0.5, 0.5, 1.5, 1.5], requires_grad=True)
    y = InwardClamp.apply(x)
    assert torch.equal(y.detach(), x.detach().clamp(0, 1))
    g = torch.tensor([-1.0, 1.0, 2.0, 1.0, -1.0])  # dL/dy
    (y * g).sum().backward()
    # Below 0: descent (x - g) moves inward only for g < 0; above 1 only for g > 0.
    assert torch.equal(x.grad, torch.tensor([-1.0, 0.0, 2.0, 1.0, 0.0]))
    # A weight below 0 that the loss wants switched on reaches the range by descent.
    w = torch.tensor([-0.3], requires_grad=True)
    opt = torch.optim.SGD([w], lr=0.1)
    for _ in range(10):
        opt.zero_grad()
        ((InwardClamp.apply(w) - 0.5) ** 2).sum().backward()
        opt.step()
    assert w.item() > 0


def test_camera_visibility_agrees_with_the_raster_depth(small):
    """The lanes it hides lie behind the surface the raster reference's z-buffer shows at
    their pixel; the ones it keeps lie on it."""
    from mi_face.backend import mi
    from mi_face.integrators.point import PointIntegrator
    from mi_face.integrators.raster import RasterIntegrator

    cam = Camera.from_fov(160, 160, 25)
    X = turned(small, 0.9)
    integ = PointIntegrator(small)
    ids = np.asarray(small.face_vertices)[None]
    occ = CameraVisibility(small)(integ, cam, torch.from_numpy(X), ids)
    r = integ.render(mi.TensorXf(X), cam, ids)
    culled = np.array(r.visible)  # back faces culled only
    hidden = culled & ~occ.camera_visible[0][ids[0]]
    z_buffer = np.array(RasterIntegrator(small).render(mi.TensorXf(X), cam).depth)[0]
    uv = np.array(r.uv).T
    at = z_buffer[np.clip(uv[:, 1].astype(int), 0, 159), np.clip(uv[:, 0].astype(int), 0, 159)]
    z = np.array(r.depth)
    assert hidden.sum() > 0.01 * culled.sum()
    assert np.mean(z[hidden] > at[hidden] + 2.0) > 0.85  # the rest: at silhouettes
    kept = culled & ~hidden
    assert np.mean(np.abs(z[kept] - at[kept]) < 2.0) > 0.9
