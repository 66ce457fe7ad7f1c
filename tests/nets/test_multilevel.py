"""The multi-level model (thesis ch. 5): its loss terms against torch references and finite
differences, the network's start, training with resume and evaluation, and the start it gives
a fit."""

import json

import numpy as np
import pytest
import torch

from mi_face.backend import dr, mi
from mi_face.camera import Camera
from mi_face.geometry import edges, uniform_laplacian
from mi_face.integrators.point import PointRender
from mi_face.losses import (
    CorrectiveWeights,
    LossWeights,
    bilinear,
    chromaticity,
    laplacian,
    reflectance_constancy,
    reflectance_sparsity,
    stabilisation,
)
from mi_face.nets.encoders import Encoder
from mi_face.nets.multilevel import (
    INITIAL_SCALE,
    MultiLevelDecoder,
    MultiLevelNet,
    skin_constancy_mask,
)
from mi_face.nets.train import load_checkpoint, load_encoder, train

from .conftest import assert_replayed, config, killed_and_resumed

CAM = Camera.from_fov(48, 48, 25)


def grid_mesh(n=5):
    """An n x n vertex grid of triangles (mm)."""
    ij = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)
    V = np.concatenate([ij * 3.0, np.zeros((n * n, 1))], 1)
    F = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, i * n + j + 1, (i + 1) * n + j, (i + 1) * n + j + 1
            F += [[a, b, d], [a, d, c]]
    return V, np.array(F)


def batched(e, B, n):
    off = (np.arange(B) * n)[:, None]
    return (mi.UInt32((e[:, 0][None] + off).ravel().astype(np.uint32)),
            mi.UInt32((e[:, 1][None] + off).ravel().astype(np.uint32)))


def test_smoothness_and_stabilisation_match_the_mesh_laplacian():
    V, F = grid_mesh()
    N, B = len(V), 2
    e = edges(F)
    rng = np.random.default_rng(0)
    D = rng.normal(size=(B, N, 3))
    deg = np.bincount(e.ravel(), minlength=N)
    d = dr.unravel(mi.Vector3f, mi.Float(D.ravel().astype(np.float32)))
    dr.enable_grad(d)
    smooth = laplacian(d, batched(e, B, N), N, mi.Float(np.tile(1.0 / deg, B).astype(
        np.float32)))
    sta = stabilisation(d, N)
    dr.backward(dr.sum(smooth) + dr.sum(sta))
    # Reference: eq. 5.12 is the uniform (one-ring mean) Laplacian I - D^-1 A, eq. 5.15 the
    # mean squared displacement, both per image; gradients by torch autograd.
    L = torch.from_numpy(uniform_laplacian(F, N).toarray())
    Dt = torch.from_numpy(D).requires_grad_(True)
    ref_smooth = ((L @ Dt) ** 2).sum((1, 2)) / N
    ref_sta = (Dt ** 2).sum((1, 2)) / N
    (ref_smooth.sum() + ref_sta.sum()).backward()
    assert np.allclose(np.array(smooth), ref_smooth.detach().numpy(), rtol=1e-5)
    assert np.allclose(np.array(sta), ref_sta.detach().numpy(), rtol=1e-5)
    grad = np.array(dr.ravel(dr.grad(d))).reshape(B, N, 3)
    assert np.allclose(grad, Dt.grad.numpy(), rtol=1e-4, atol=1e-6)


def fake_render(albedo, uv, front, B, S):
    z = mi.Float(np.ones(B * S, np.float32))
    return PointRender(uv=uv, color=albedo, visible=front, front=front, depth=z,
                       position=mi.Point3f(z, z, z), normal=mi.Normal3f(z, z, z),
                       albedo=albedo, shading=albedo, vertex_ids=np.zeros(B * S, np.int64),
                       batch=B, per_image=S)


def test_reflectance_sparsity_and_constancy_match_a_torch_reference():
    V, F = grid_mesh()
    S, B = len(V), 2
    e = edges(F)
    rng = np.random.default_rng(1)
    R = rng.uniform(0.2, 0.8, (B, S, 3))
    uv_np = rng.uniform(2, 46, (B * S, 2))
    front_np = rng.random(B * S) > 0.2
    image = mi.TensorXf(rng.uniform(0.05, 1, (B, 48, 48, 3)).astype(np.float32))
    albedo = dr.unravel(mi.Color3f, mi.Float(R.ravel().astype(np.float32)))
    dr.enable_grad(albedo)
    uv = mi.Point2f(uv_np.T.astype(np.float32))
    render = fake_render(albedo, uv, mi.Bool(front_np), B, S)
    cw = CorrectiveWeights()
    pairs_np = (np.repeat(np.arange(B * S), 3), rng.integers(0, S, B * S * 3)
                + np.repeat(np.arange(B), S * 3) * S)
    pairs = tuple(mi.UInt32(p.astype(np.uint32)) for p in pairs_np)
    sparse = reflectance_sparsity(render, image, batched(e, B, S), cw.falloff, cw.power, cw.eps)
    const = reflectance_constancy(render, pairs, S)
    dr.backward(dr.sum(sparse) + dr.sum(const))

    lanes = mi.UInt32(np.repeat(np.arange(B), S).astype(np.uint32))
    chroma = np.array(dr.ravel(chromaticity(bilinear(image, uv, lanes)))).reshape(B, S, 3)
    Rt = torch.from_numpy(R).requires_grad_(True)
    fr = front_np.reshape(B, S)
    i, j = e[:, 0], e[:, 1]
    w = np.where(fr[:, i] & fr[:, j], np.exp(-cw.falloff * np.linalg.norm(
        chroma[:, i] - chroma[:, j], axis=-1)), 1.0)
    diff = ((Rt[:, i] - Rt[:, j]) ** 2).sum(-1) + cw.eps ** 2
    ref_sparse = (2 * torch.from_numpy(w) * diff ** (cw.power / 2)).sum(1) / S
    flat = Rt.reshape(B * S, 3)
    ref_const = ((flat[pairs_np[0]] - flat[pairs_np[1]]) ** 2).sum(-1).reshape(B, -1).sum(1) / S
    (ref_sparse.sum() + ref_const.sum()).backward()
    assert np.allclose(np.array(sparse), ref_sparse.detach().numpy(), rtol=1e-4)
    assert np.allclose(np.array(const), ref_const.detach().numpy(), rtol=1e-4)
    grad = np.array(dr.ravel(dr.grad(albedo))).reshape(B, S, 3)
    assert np.allclose(grad, Rt.grad.numpy(), rtol=1e-3, atol=1e-5)


@pytest.fixture(scope="module")
def net(small):
    lay = small.layout()
    torch.manual_seed(0)
    return MultiLevelNet(small, Encoder(lay, lay.join(lay.default()), "resnet18", 8, grid=2),
                         geometry=5, reflectance=4)


def test_the_final_level_starts_at_the_base_level(small, net):
    code = net(torch.rand(2, 3, 48, 48))
    g = small.layout().slices()["gamma"]
    assert torch.equal(code.final_gamma, code.base[:, g])
    assert not code.vertex_offset.any() and not code.albedo_offset.any()
    assert code.vertex_offset.shape == (2, small.n_vertices * 3)
    # The bases start as smooth unit-RMS fields of the face area (its largest connected
    # piece), one axis / channel each.
    theta = net.correctives.geometry.detach().numpy()
    face = np.abs(theta).sum((0, 2)) > 0
    assert not (face & ~small.face_mask).any() and face.sum() > 0.9 * small.face_mask.sum()
    rms = np.sqrt((theta[:, face] ** 2).sum((1, 2)) / face.sum())
    assert np.allclose(rms, INITIAL_SCALE["geometry"], rtol=1e-3)
    assert (np.abs(theta[1, face]).sum(0) > 0).tolist() == [False, True, False]
    groups = {grp["name"]: grp["lr"] for grp in net.param_groups(1e-3)}
    assert groups["geometry_correctives"] == pytest.approx(5e-3)
    assert groups["reflectance_correctives"] == pytest.approx(1e-2)
    # Every parameter in one group.
    assert sum(len(grp["params"]) for grp in net.param_groups(1e-3)) == \
        len(list(net.parameters()))


def test_skin_constancy_mask_leaves_out_eyes_and_beard(builtin):
    m = skin_constancy_mask(builtin)
    assert 0.3 * builtin.face_mask.sum() < m.sum() < builtin.regions["skin"].sum()
    assert not (m & ~builtin.regions["skin"]).any()
    chin = builtin.landmarks[8]
    assert not m[chin]


@pytest.mark.parametrize("visibility, foreshortening", [(False, False), (True, False),
                                                        (False, True)])
def test_decoder_gradient_matches_finite_differences(small, net, visibility, foreshortening):
    rng = np.random.default_rng(3)
    img = torch.from_numpy(rng.uniform(0, 1, (1, 48, 48, 3)).astype(np.float32))
    code = net(img.permute(0, 3, 1, 2).contiguous()).detach()
    code.base[:, small.layout().slices()["gamma"].start] += 0.5
    code.final_gamma[:, 0] += 0.6
    code.albedo_offset += 0.2 * torch.from_numpy(rng.normal(size=code.albedo_offset.shape))
    # No photometric or sparsity term for the geometry direction: moving vertices changes
    # the visible set and the sparsity's image weights, which the gradient holds constant.
    # (Geometry priors at weights that keep the energy near 1, for float32 differences.)
    for weights, cw, field in (
            (LossWeights(reg=1e-2), CorrectiveWeights(), "albedo_offset"),
            (LossWeights(photo=0.0, reg=1e-2),
             CorrectiveWeights(sparsity=0.0, smooth=10.0, stabilisation=1.0), "vertex_offset")):
        if field == "vertex_offset":
            code.vertex_offset += 0.5 * torch.from_numpy(rng.normal(
                size=code.vertex_offset.shape).astype(np.float32))
        dec = MultiLevelDecoder(small, CAM, weights, cw, samples=200, visibility=visibility,
                                foreshortening=foreshortening)
        x = getattr(code, field).clone().requires_grad_(True)

        def energy(value, dec=dec, field=field):
            setattr(code, field, value)
            dec.sampler.reseed(0)  # the same vertex samples and skin pairs each time
            return dec(code, img).sum()

        energy(x).backward()
        d = torch.from_numpy(rng.normal(size=x.shape).astype(np.float32))
        # The geometry's terms are quadratic, so a large step is exact and rises above the
        # rounding of the energy's parallel sums (at 1e-2 they cost 3 % in one run of ten).
        h = 0.1 if field == "vertex_offset" else 1e-2
        fd = (float(energy(x.detach() + h * d)) - float(energy(x.detach() - h * d))) / (2 * h)
        setattr(code, field, x.detach())
        assert float((x.grad * d).sum()) == pytest.approx(fd, rel=2e-2), field


def test_multilevel_training_resumes_exactly_evaluates_both_levels_and_starts_a_fit(
        corpus, tmp_path, builtin):
    mofa = tmp_path / "mofa"
    train(config(corpus, mofa, steps=2, val_data=""), progress=lambda m: None)
    kw = dict(network="multilevel", identity_modes=5, pretrain_steps=2, geometry_correctives=4,
              reflectance_correctives=3, landmarks=True, init=str(mofa / "checkpoint.pt"),
              weight_schedule={"photo": [[2, 0.2]], "reg": [[2, 0.003]]})
    messages = []
    train(config(corpus, tmp_path / "a", **kw), progress=messages.append)
    assert any("step 1: base level" in m for m in messages)
    assert any("step 3: both levels" in m for m in messages)
    b = killed_and_resumed(config(corpus, tmp_path / "b", **kw))
    a = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    assert_replayed(a, b, lr=1e-2)  # the reflectance correctives' rate (10 x 1e-3)
    # The correctives moved once both levels were on; the base started from the MoFA run's
    # first 5 identity modes.
    m = load_checkpoint(mofa / "checkpoint.pt")
    assert a["encoder"]["correctives.geometry"].shape == (4, builtin.n_vertices, 3)
    assert a["encoder"]["encoder.head.parts.alpha.weight"].shape[0] == 5
    assert m["encoder"]["head.parts.alpha.weight"].shape[0] == builtin.n_id
    rates = {g["name"]: g["initial_lr"] for g in a["optimizer"]["param_groups"]}
    assert rates["reflectance_correctives"] == pytest.approx(10 * rates["backbone"])
    val = json.loads((tmp_path / "a" / "val.jsonl").read_text().splitlines()[-1])
    assert {"geometric_mm", "geometric_final_mm", "photometric_final", "corrective_mm",
            "identity_mm"} <= set(val)
    assert val["corrective_mm"] > 0 and val["geometric_final_mm"] != val["geometric_mm"]

    # A fit's start: codes in the full model's layout (the modes past 5 zero), the model with
    # the image's correctives folded in.
    from mi_face.data.corpus import Corpus
    from mi_face.fitting import Observation
    from mi_face.nets.inference import predict_start

    net, _, camera, _ = load_encoder(tmp_path / "a" / "checkpoint.pt")
    image = Corpus(corpus).get([0])["images"][0]
    start = predict_start(tmp_path / "a" / "checkpoint.pt", builtin, camera,
                          [Observation(image)])
    with torch.no_grad():
        out = net(torch.from_numpy(image[None]).permute(0, 3, 1, 2).contiguous())
    alpha = builtin.layout().slices()["alpha"]
    assert start.codes.shape == (1, builtin.layout().size)
    assert not start.codes[0, alpha][5:].any() and start.codes[0, alpha][:5].any()
    assert np.allclose(start.model.mean_shape, builtin.mean_shape + out.vertex_offset.numpy(
        ).reshape(-1, 3), atol=1e-4)
