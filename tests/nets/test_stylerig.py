"""StyleRig (nets.stylerig): the generator's view, RigNet, the losses against references, a
resumed training run, bad input. A corpus is made without the detector: its landmarks are
the reader's own face's projected landmark vertices."""

import dataclasses
import json

import numpy as np
import pytest
import torch

from mi_face.data.color import srgb_to_linear
from mi_face.data.framing import Framing
from mi_face.errors import ConfigError
from mi_face.nets.stylerig import (
    COMPONENTS,
    Controls,
    FaceReader,
    GeneratorView,
    RigConfig,
    RigCorpus,
    RigLoss,
    RigNet,
    consistency_loss,
    corpus_batch,
    edit_loss,
    framing_from_state,
    framing_state,
    load_rig,
    reconstruction_loss,
    rig_loss,
    rig_networks,
    srgb_to_linear_torch,
    train_rignet,
    with_component,
)
from tests.nets.rig_fixtures import ENCODER, FRAMING, reader_or_skip, tiny_corpus


def test_srgb_to_linear_torch_matches_numpy():
    c = np.linspace(0, 1, 101)
    np.testing.assert_allclose(srgb_to_linear_torch(torch.from_numpy(c)).numpy(),
                               srgb_to_linear(c), atol=1e-12)


def test_view_resamples_through_the_framing():
    """A generated image whose sRGB value is a linear ramp in u: the view's pixel at view
    position q shows the ramp's value at the framing's generator position of q."""
    view = GeneratorView(FRAMING, 48)
    u = (np.arange(64) + 0.5) / 64
    ramp = np.broadcast_to(u[None, :], (64, 64))
    img = torch.from_numpy(np.stack([2 * ramp - 1] * 3)[None].astype(np.float32))
    out = view(img)[0].numpy()
    # the framing maps the view's pixel centres to generator pixels
    centres = FRAMING.to_photo(np.stack([(np.arange(48) + 0.5)] * 2, 1))
    expected = srgb_to_linear(np.clip(centres[:, 0] / 64, 0.5 / 64, 63.5 / 64))
    np.testing.assert_allclose(out[0, :, 0], expected, atol=2e-3)
    assert view.landmarks_to_view(np.array([[128.0, 128.0]])).shape == (1, 2)
    np.testing.assert_allclose(view.landmarks_to_view(np.array([[128.0, 160.0]])),
                               FRAMING.to_net(np.array([[32.0, 40.0]])))


def test_view_gradient_matches_finite_differences():
    view = GeneratorView(FRAMING, 16).double()
    x = (torch.rand(1, 3, 64, 64, dtype=torch.float64) * 1.6 - 0.8).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda t: view(t).sum(-1)[:, ::5, ::5], (x,), eps=1e-6,
                                    atol=1e-5)


@pytest.mark.parametrize("kind", ["linear", "anchored"])
def test_rignet_starts_as_the_identity_and_its_gradient_checks(kind):
    net = RigNet(7, kind, hidden=8)
    z, p, p0 = torch.randn(3, 100), torch.randn(3, 7), torch.randn(3, 7)
    torch.testing.assert_close(net(z, p, p0), z)
    assert float(reconstruction_loss(net, z, p).sum().detach()) == 0.0
    net = RigNet(7, kind, hidden=8).double()
    last = net.decode if kind == "linear" else net.decode[-1]
    torch.nn.init.normal_(last.weight, std=0.1)
    zd, pd, p0d = (t.double().requires_grad_(True) for t in (z, p, p0))
    assert torch.autograd.gradcheck(lambda a, b, c: net(a, b, c), (zd, pd, p0d))
    if kind == "anchored":
        torch.testing.assert_close(net(zd, p0d, p0d), zd)  # the identity at its own reading
        with pytest.raises(ConfigError, match="own controls"):
            net(zd, pd)
    else:
        assert float(reconstruction_loss(net, zd, pd).sum().detach()) > 0
    with pytest.raises(ConfigError, match="unknown RigNet"):
        RigNet(7, "deep")


def test_with_component_and_controls():
    a, b = torch.zeros(2, 10), torch.ones(2, 10)
    out = with_component(a, b, slice(3, 5))
    assert out[:, 3:5].eq(1).all() and out[:, :3].eq(0).all() and out[:, 5:].eq(0).all()
    assert a.eq(0).all()  # not modified in place


@pytest.fixture(scope="module")
def reader():
    return reader_or_skip()


@pytest.fixture(scope="module")
def corpus(reader):
    return tiny_corpus(reader, 6)


def test_controls_standardise_the_corpus(reader, corpus):
    controls = Controls.of_corpus(reader.layout, corpus.codes)
    lay = reader.layout.slices()
    codes = torch.from_numpy(corpus.codes).float()
    for name, part in COMPONENTS.items():
        p = controls(codes, name)
        assert p.shape == (len(corpus), lay[part].stop - lay[part].start)
        torch.testing.assert_close(p.mean(0), torch.zeros(p.shape[1]), atol=1e-4, rtol=0)
        torch.testing.assert_close(p.std(0, unbiased=False), torch.ones(p.shape[1]),
                                   atol=1e-3, rtol=0)


def test_edit_and_consistency_losses_against_the_decoder(reader, corpus):
    """The losses are the decoder's energy of the codes the chapter composes."""
    cfg = RigConfig()
    loss = RigLoss(cfg, reader.model, reader.camera)
    w = corpus_batch(reader, corpus, np.array([0, 1]))
    v = corpus_batch(reader, corpus, np.array([2, 3]))
    edited = torch.from_numpy(corpus.codes[[4, 5]]).float()
    part = reader.layout.slices()["rotation"]
    loss.reseed([0])
    e = edit_loss(loss, "pose", part, edited, v)
    loss.reseed([0])
    p_edit = v["codes"].clone()
    p_edit[:, part] = edited[:, part]
    ref = loss.render["pose"](p_edit, v["images"], v["landmarks"], v["confidence"])
    torch.testing.assert_close(e, ref)
    loss.reseed([0])
    c = consistency_loss(loss, "pose", part, edited, w)
    loss.reseed([0])
    p_consist = edited.clone()
    p_consist[:, part] = w["codes"][:, part]
    torch.testing.assert_close(c, loss.render["pose"](p_consist, w["images"], w["landmarks"],
                                                      w["confidence"]))
    # a face's own reading against its own face beats another face's pose on it
    loss.reseed([1])
    own = loss("pose", v["codes"], v["images"], v["landmarks"], v["confidence"])
    loss.reseed([1])
    other = loss("pose", with_component(v["codes"], w["codes"], part), v["images"],
                 v["landmarks"], v["confidence"])
    assert (other >= own - 1e-6).all()


def test_rig_loss_trains_rignet_alone(reader, corpus):
    cfg = RigConfig(samples=300)
    controls = Controls.of_corpus(reader.layout, corpus.codes)
    nets = rig_networks(controls, cfg)
    for net in nets.values():
        torch.nn.init.normal_(net.decode[-1].weight, std=0.01)
    loss = RigLoss(cfg, reader.model, reader.camera)
    w = corpus_batch(reader, corpus, np.array([0, 1]))
    v = corpus_batch(reader, corpus, np.array([2, 3]))
    from mi_face.nets.stylerig import KeepScale

    with pytest.raises(ConfigError, match="KeepScale"):
        rig_loss(nets, reader, controls, loss, cfg, w, v)
    total, terms = rig_loss(nets, reader, controls, loss, cfg, w, v,
                            KeepScale(reader.model, corpus.codes))
    assert torch.isfinite(total) and set(terms) == {"rec", "edit", "consist", "keep"}
    assert terms["keep"] > 0
    assert terms["rec"] == 0.0  # anchored networks reproduce their sources exactly
    total.backward()
    assert all(net.decode[-1].weight.grad.abs().sum() > 0 for net in nets.values())
    assert all(p.grad is None for p in reader.parameters())


def test_training_resumes_and_the_rig_loads(reader, corpus, tmp_path):
    path = tmp_path / "corpus.npz"
    corpus.save(path)
    assert len(RigCorpus.load(path)) == len(corpus)
    cfg = RigConfig(out=str(tmp_path / "a"), encoder=str(ENCODER), corpus=str(path), steps=3,
                    batch_size=1, samples=200, checkpoint_every=1, lr=1e-2)

    def killed_in_step_2(message):
        if "step 2/" in message:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_rignet(dataclasses.replace(cfg, steps=3), progress=killed_in_step_2)
    train_rignet(cfg, resume=True, progress=lambda m: None)
    straight = dataclasses.replace(cfg, out=str(tmp_path / "b"))
    train_rignet(straight, progress=lambda m: None)
    a = torch.load(tmp_path / "a" / "checkpoint.pt", weights_only=True)
    b = torch.load(tmp_path / "b" / "checkpoint.pt", weights_only=True)
    assert a["step"] == b["step"] == 3
    # A replay of the same steps: the same losses, step by step (other batches would give
    # other losses), and weights apart by rounding only, which Adam can turn into parts of a
    # step where a gradient is about zero (Dr.Jit's backward adds atomically, in any order).
    logs = [[json.loads(line) for line in (tmp_path / r / "log.jsonl").read_text().splitlines()]
            for r in ("a", "b")]
    assert [r["step"] for r in logs[0]] == [1, 2, 3]
    for ra, rb in zip(*logs, strict=True):
        assert ra["loss"] == pytest.approx(rb["loss"], rel=1e-3)
    for k in a["rignet"]:
        assert (a["rignet"][k] - b["rignet"][k]).abs().max() < 3 * cfg.lr, k
    rig = load_rig(tmp_path / "a" / "checkpoint.pt")
    z = torch.from_numpy(corpus.z[:2])
    with torch.no_grad():
        codes = torch.from_numpy(corpus.codes[:2]).float()
        for name in COMPONENTS:
            torch.testing.assert_close(rig.edit(z, codes, name, codes), z)  # its own reading
            assert rig.edit(z, codes.flip(0), name).shape == (2, 100)
        with pytest.raises(ConfigError, match="unknown component"):
            rig.edit(z, codes, "hair")
    assert len(rig.faces) == len(corpus)
    # a fresh run refuses the folder that holds one
    with pytest.raises(ConfigError, match="--resume"):
        train_rignet(cfg, progress=lambda m: None)


def test_bad_input(reader, corpus, tmp_path):
    for bad in (dict(steps=0), dict(lr=0.0), dict(rec=-1.0), dict(photo={"pose": 1.0}),
                dict(network="deep"),
                dict(land={**RigConfig().land, "light": float("nan")})):
        with pytest.raises(ConfigError):
            RigConfig(**bad).check()
    with pytest.raises(ConfigError, match="encoder"):
        train_rignet(RigConfig(out=str(tmp_path / "x")))
    with pytest.raises(ConfigError, match="not a RigNet checkpoint"):
        load_rig(ENCODER)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"junk")
    with pytest.raises(ConfigError, match="not a RigNet corpus"):
        RigCorpus.load(junk)
    short = dataclasses.replace(corpus, codes=corpus.codes[:, :10])
    short.save(tmp_path / "short.npz")
    with pytest.raises(ConfigError, match="another model"):
        train_rignet(RigConfig(out=str(tmp_path / "y"), encoder=str(ENCODER),
                               corpus=str(tmp_path / "short.npz"), steps=1))


def test_framing_state_round_trips():
    f = framing_from_state(framing_state(FRAMING))
    assert isinstance(f, Framing)
    np.testing.assert_allclose(f.to_net(np.array([[3.0, 4.0]])),
                               FRAMING.to_net(np.array([[3.0, 4.0]])))


def test_reader_refuses_other_networks(tmp_path):
    with pytest.raises(ConfigError):
        FaceReader.load(tmp_path / "missing.pt", FRAMING)


def test_keep_loss_counts_the_kept_groups_in_swap_units(reader):
    from mi_face.nets.stylerig import KEPT_GROUPS, KeepScale, keep_loss

    rng = np.random.default_rng(0)
    codes = rng.normal(size=(400, reader.layout.size)) * 0.1
    scale = KeepScale(reader.model, codes)
    a, b = (torch.from_numpy(codes[k::2][:150]).float() for k in (0, 1))
    for g in KEPT_GROUPS:  # another face's group costs about 1
        assert float(scale.group(g, a - b).mean()) == pytest.approx(1.0, rel=0.25), g
    assert float(keep_loss(a, a, "pose", scale).abs().max()) == 0.0
    # the edited component is free; the others are not
    s = reader.layout.slices()
    moved = a.clone()
    moved[:, s["rotation"]] = b[:, s["rotation"]]
    assert float(keep_loss(moved, a, "pose", scale).max()) == 0.0
    assert float(keep_loss(moved, a, "light", scale).mean()) == pytest.approx(
        float(scale.group("rotation", moved - a).mean()))
    # the identity's unit is its mesh: the squared vertex distance through the basis
    d = torch.zeros(1, reader.layout.size)
    d[0, s["alpha"].start] = 1.0
    B = reader.model.id_basis[0]
    assert float(scale.group("identity", d)) * scale.norm["identity"] == pytest.approx(
        float((B ** 2).sum(-1).mean()), rel=1e-4)
