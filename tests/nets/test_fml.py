"""FML (thesis ch. 6): the deformation graph and its skinning, the orthogonal complement layer,
the loss terms against torch references and finite differences, the multi-frame network, and
training with resume, evaluation and a fit's start on a multi-frame corpus."""

import json

import numpy as np
import pytest
import torch

from mi_face.backend import dr, mi
from mi_face.camera import Camera
from mi_face.data.corpus import generate
from mi_face.errors import ConfigError
from mi_face.losses import FMLWeights, graph_smoothness, photometric
from mi_face.nets.encoders import Encoder
from mi_face.nets.fml import (
    FMLDecoder,
    FMLNet,
    deformation_graph,
    expression_complement,
    frame_model,
    ocl,
)
from mi_face.nets.train import load_checkpoint, load_encoder, train

from .conftest import assert_replayed, config, killed_and_resumed

CAM = Camera.from_fov(48, 48, 25)


@pytest.fixture(scope="module")
def graph(small):
    return deformation_graph(small, 60)


@pytest.fixture(scope="module")
def net(small, graph):
    lay = frame_model(small).layout()
    torch.manual_seed(0)
    return FMLNet(small, graph, Encoder(lay, lay.join(lay.default()), "resnet18", 8, grid=2),
                  identity=5, appearance=4)


def test_the_skinning_is_local_and_moves_a_rigid_translation_exactly(small, graph):
    S = graph.weights
    assert S.shape == (small.n_vertices, 60) and len(graph.nodes) == 60
    assert np.allclose(np.asarray(S.sum(1)).ravel(), 1.0)
    assert (np.diff(S.indptr) <= 4).all() and S.data.min() >= 0
    t = np.array([1.0, -2.0, 0.5])
    assert np.allclose(S @ np.tile(t, (60, 1)), t)
    # Graph neighbours skin a common vertex.
    i, j = graph.edges[0]
    shared = (S[:, i].toarray().ravel() > 0) & (S[:, j].toarray().ravel() > 0)
    assert shared.any()


def test_ocl_removes_the_expression_span_from_the_identity(small, graph):
    Q = torch.from_numpy(expression_complement(small, graph))
    theta = torch.randn(Q.shape[0], 7, dtype=torch.float64)
    out = ocl(theta, Q)
    assert float((Q.T @ out).abs().max()) < 1e-10  # B_G^T OCL(theta) = 0 (eq. 6.5)
    assert torch.allclose(ocl(out, Q), out)  # a projection
    assert Q.shape[1] == small.n_exp and torch.allclose(Q.T @ Q, torch.eye(small.n_exp,
                                                                          dtype=Q.dtype))


def test_graph_smoothness_and_squared_photometric_match_torch():
    rng = np.random.default_rng(0)
    P, G = 2, 5
    e = np.array([[0, 1], [1, 2], [2, 3], [3, 4], [0, 4]])
    T = rng.normal(size=(P, G, 3))
    t = dr.unravel(mi.Vector3f, mi.Float(T.ravel().astype(np.float32)))
    dr.enable_grad(t)
    off = (np.arange(P) * G)[:, None]
    edges = tuple(mi.UInt32((e[:, k][None] + off).ravel().astype(np.uint32)) for k in (0, 1))
    value = graph_smoothness(t, edges, G)
    dr.backward(dr.sum(value))
    Tt = torch.from_numpy(T).requires_grad_(True)
    ref = 2 * ((Tt[:, e[:, 0]] - Tt[:, e[:, 1]]) ** 2).sum((1, 2))
    ref.sum().backward()
    assert np.allclose(np.array(value), ref.detach().numpy(), rtol=1e-5)
    assert np.allclose(np.array(dr.ravel(dr.grad(t))).reshape(P, G, 3), Tt.grad.numpy(),
                       rtol=1e-4)


def test_the_network_pools_identity_over_any_number_of_frames(small, net):
    images = torch.rand(6, 3, 48, 48)
    with torch.no_grad():
        net.heads["alpha"].weight.normal_(0, 0.1)  # a non-trivial identity
        three = net(images, 3)
        one = net(images, 1)
        net.heads["alpha"].weight.zero_()
    assert three.frames.shape == (6, frame_model(small).layout().size)
    assert three.alpha.shape == (2, 5) and one.alpha.shape == (6, 5)
    N3 = small.n_vertices * 3
    assert three.vertex_offset.shape == (6, N3) and three.albedo.shape == (6, N3)
    # One identity per person: the frames of a person share it, people differ.
    assert torch.equal(three.vertex_offset[0], three.vertex_offset[2])
    assert not torch.equal(three.vertex_offset[0], three.vertex_offset[3])
    assert not torch.equal(one.vertex_offset[0], one.vertex_offset[1])
    # The pooled identity of frames 0-2 is the identity of their mean mid-level features.
    assert torch.allclose(three.node_displacement.reshape(2, -1)[0],
                          (ocl(net.identity_basis, net.complement) @ three.alpha[0]).ravel(),
                          atol=1e-5)


def test_a_towers_identity_is_read_from_the_frames_mean_pooled_features(small, graph):
    lay = frame_model(small).layout()
    torch.manual_seed(0)
    net = FMLNet(small, graph, Encoder(lay, lay.join(lay.default()), "resnet18", 8, grid=2),
                 identity=5, appearance=4, identity_features="towers").eval()
    assert not hasattr(net, "identity_branch")
    images = torch.rand(6, 3, 48, 48)
    with torch.no_grad():
        net.heads["alpha"].weight.normal_(0, 0.1)
        three = net(images, 3)
        f = net.encoder.backbone(images)  # the towers' pooled features, per frame
        assert torch.allclose(three.alpha, net.heads["alpha"](f.reshape(2, 3, -1).mean(1)),
                              atol=1e-6)
    assert torch.equal(three.vertex_offset[0], three.vertex_offset[2])
    groups = net.param_groups(1e-3)
    assert sum(len(g["params"]) for g in groups) == len(list(net.parameters()))
    with pytest.raises(ConfigError, match="identity_features"):
        FMLNet(small, graph, Encoder(lay, lay.join(lay.default()), "resnet18", 8, grid=2),
               identity_features="pooled")


def test_the_face_model_has_its_own_rates(net):
    groups = {g["name"]: g["lr"] for g in net.param_groups(1e-3, model_lr={"identity": 100})}
    assert groups["identity_basis"] == pytest.approx(0.1)
    assert groups["appearance"] == groups["identity_branch"] == pytest.approx(1e-3)
    assert sum(len(g["params"]) for g in net.param_groups(1e-3)) == len(list(net.parameters()))


@pytest.mark.parametrize("visibility, foreshortening", [(False, False), (True, False),
                                                        (False, True)])
def test_decoder_gradient_matches_finite_differences(small, graph, net, visibility,
                                                     foreshortening):
    rng = np.random.default_rng(2)
    img = torch.from_numpy(rng.uniform(0, 1, (2, 48, 48, 3)).astype(np.float32))
    dec = FMLDecoder(small, graph, CAM, FMLWeights(sparsity=1e-2), samples=300,
                     visibility=visibility, foreshortening=foreshortening)
    with torch.no_grad():
        code = net.eval()(img.permute(0, 3, 1, 2).contiguous(), 2)  # one person: no batch stats
    net.train()
    code.frames[:, frame_model(small).layout().slices()["gamma"].start] += 0.5
    code.node_displacement += torch.from_numpy(rng.normal(size=code.node_displacement.shape)
                                               .astype(np.float32))
    x = code.albedo.clone().requires_grad_(True)

    def energy(albedo):
        code.albedo = albedo
        dec.sampler.reseed(0)
        return dec(code, img, 2).sum()

    energy(x).backward()
    d = torch.from_numpy(rng.normal(size=x.shape).astype(np.float32))
    h = 1e-2
    fd = (float(energy(x.detach() + h * d)) - float(energy(x.detach() - h * d))) / (2 * h)
    assert float((x.grad * d).sum()) == pytest.approx(fd, rel=2e-2)
    # The node displacements' gradient is the smoothness term's (no render depends on them).
    t = code.node_displacement.clone().requires_grad_(True)
    code.node_displacement = t
    code.albedo = x.detach()
    dec.sampler.reseed(0)
    dec(code, img, 2).sum().backward()
    e = graph.edges
    ref = t.detach().clone().requires_grad_(True)
    (2 * ((ref[:, e[:, 0]] - ref[:, e[:, 1]]) ** 2).sum() * dec.w.smooth).backward()
    assert torch.allclose(t.grad, ref.grad, rtol=1e-3, atol=1e-7)


def test_squared_photometric_is_the_mean_squared_residual(small):
    from mi_face.integrators.point import PointIntegrator, code_tensor

    lay = small.layout()
    x = code_tensor(lay, lay.default())
    r = PointIntegrator(small).render(x, CAM)
    img = mi.TensorXf(np.full((1, 48, 48, 3), 0.3, np.float32))
    col = np.array(r.color).T
    vis = np.array(r.visible)
    ref = (((0.3 - col) ** 2).sum(1) + 1e-8)[vis].mean()
    assert float(photometric(r, img, power=2.0)[0]) == pytest.approx(ref, rel=1e-4)


@pytest.fixture(scope="module")
def frames_corpus(tmp_path_factory):
    d = tmp_path_factory.mktemp("frames")
    generate(d, 8, "builtin", size=64, spp=2, shard_size=4, frames=2, renderer="raster",
             progress=lambda m: None)
    return d


def test_fml_trains_resumes_evaluates_and_starts_a_fit(frames_corpus, tmp_path, builtin):
    kw = dict(network="fml", graph_nodes=60, identity_dims=4, appearance_dims=3,
              landmarks=True, samples=0)
    train(config(frames_corpus, tmp_path / "a", **kw), progress=lambda m: None)
    b = killed_and_resumed(config(frames_corpus, tmp_path / "b", **kw))
    a = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    assert_replayed(a, b)
    assert "skinning" not in a["encoder"]  # rebuilt from the model, not stored
    val = json.loads((tmp_path / "a" / "val.jsonl").read_text().splitlines()[-1])
    assert val["frames"] == 2 and val["images"] == 2
    assert {"geometric_mm", "geometric_single_mm", "identity_mm", "identity_single_mm",
            "baseline_mm", "photometric", "landmark_px"} <= set(val)
    from mi_face.data.corpus import Corpus
    from mi_face.nets.evaluate import evaluate_fml

    net, model, camera, _ = load_encoder(tmp_path / "a" / "checkpoint.pt")
    scores = evaluate_fml(net, model, camera, Corpus(frames_corpus), per_image=True)
    each = scores.pop("per_image")
    assert len(each["identity_mm"]) == scores["images"] == 8
    assert scores["identity_mm"] == pytest.approx(np.mean(each["identity_mm"]))

    # A MoFA encoder starts the per-frame towers (at rate 0 they keep its weights).
    train(config(frames_corpus, tmp_path / "mofa", steps=1, val_data=""),
          progress=lambda m: None)
    train(config(frames_corpus, tmp_path / "init", steps=1, val_data="", lr=0.0,
                 init=str(tmp_path / "mofa" / "checkpoint.pt"), **kw), progress=lambda m: None)
    m = load_checkpoint(tmp_path / "mofa" / "checkpoint.pt")["encoder"]
    f = load_checkpoint(tmp_path / "init" / "checkpoint.pt")["encoder"]
    assert torch.equal(f["encoder.head.parts.delta.weight"], m["head.parts.delta.weight"])
    assert "encoder.head.parts.alpha.weight" not in f
    # A run whose identity reads the towers' features loads as it trained.
    train(config(frames_corpus, tmp_path / "towers", steps=1, val_data="",
                 identity_features="towers", **kw), progress=lambda m: None)
    towers, *_ = load_encoder(tmp_path / "towers" / "checkpoint.pt")
    assert towers.identity_features == "towers" and not hasattr(towers, "identity_branch")

    from mi_face.fitting import Observation
    from mi_face.nets.inference import predict_start

    images = list(Corpus(frames_corpus).get([0, 1])["images"])
    start = predict_start(tmp_path / "a" / "checkpoint.pt", builtin, camera,
                          [Observation(i) for i in images])
    with torch.no_grad():
        out = net(torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).contiguous(), 2)
    assert start.codes.shape == (2, builtin.layout().size)
    assert not start.codes[:, builtin.layout().slices()["alpha"]].any()
    assert np.allclose(start.model.mean_shape, builtin.mean_shape + out.vertex_offset[0].numpy(
        ).reshape(-1, 3), atol=1e-4)
    assert np.allclose(start.model.albedo_mean, np.clip(out.albedo[0].numpy().reshape(-1, 3),
                                                        0, 1), atol=1e-5)


def test_graph_nodes_out_of_range_is_one_error(small):
    from mi_face.errors import ConfigError
    from mi_face.nets.fml import deformation_graph

    for nodes in (3, small.n_vertices):
        with pytest.raises(ConfigError, match="graph_nodes must be between 4 and"):
            deformation_graph(small, nodes)
