"""PIE (nets.pie): the terms against references, the hierarchical optimisation lowering the
energy, the embedding's file, bad input."""

import dataclasses

import numpy as np
import pytest
import torch

from mi_face.errors import ConfigError
from mi_face.nets.generator import latents
from mi_face.nets.pie import (
    Embedding,
    PIEConfig,
    PortraitTarget,
    embed,
    identity_energy,
    pie_energy,
    prior_energy,
    synthesis_energy,
)
from mi_face.nets.stylerig import Controls, Rig, RigConfig, RigLoss, corpus_batch, rig_networks
from tests.nets.rig_fixtures import reader_or_skip, tiny_corpus


@pytest.fixture(scope="module")
def rig():
    reader = reader_or_skip()
    corpus = tiny_corpus(reader, 4)
    controls = Controls.of_corpus(reader.layout, corpus.codes)
    cfg = RigConfig(samples=200, hidden=16)
    nets = rig_networks(controls, cfg)
    for net in nets.values():
        torch.nn.init.normal_(net.decode[-1].weight, std=0.01)
    return Rig(nets.eval(), reader, controls, cfg, corpus)


def generated_target(rig, z) -> PortraitTarget:
    """The target whose photo is the generator's own face of z, as the reader sees it."""
    reader = rig.reader
    with torch.no_grad():
        g = reader.generator(z)
        view = reader.view(g)
        codes = reader.read_images(view)
    faces = rig.faces
    return PortraitTarget(g, view, torch.from_numpy(faces.landmarks[:1]),
                          torch.from_numpy(faces.confidence[:1]), codes)


def test_prior_is_zero_on_the_typical_shell():
    z = torch.randn(1, 100)
    assert float(prior_energy(z / z.norm() * 10)) == pytest.approx(0, abs=1e-10)
    assert float(prior_energy(torch.zeros(1, 100))) == pytest.approx(1.0)
    zd = torch.randn(1, 100, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(prior_energy, (zd,))


def test_synthesis_is_zero_at_the_photos_own_latent(rig):
    z = latents(1, 3)
    target = generated_target(rig, z)
    with torch.no_grad():
        at = synthesis_energy(rig, PIEConfig(), rig.reader.generator(z), target)
        off = synthesis_energy(rig, PIEConfig(), rig.reader.generator(latents(1, 4)), target)
    assert float(at) == pytest.approx(0, abs=1e-8) and float(off) > 1e-3


def test_identity_term_vanishes_for_an_anchored_rignet(rig):
    z = latents(2, 5)
    with torch.no_grad():
        codes = rig.reader.read(z)
    for name in ("pose", "expression", "light"):
        assert float(identity_energy(rig, z, codes, name).detach()) == pytest.approx(0, abs=1e-8)


def test_energy_terms_and_embedding(rig, tmp_path):
    z = latents(1, 3)
    target = generated_target(rig, z)
    loss = RigLoss(rig.config, rig.reader.model, rig.reader.camera)
    v = corpus_batch(rig.reader, rig.faces, np.array([0, 1]))
    emb = Embedding(z.clone(), torch.zeros(1, 512, 4, 4))
    total, terms = pie_energy(rig, PIEConfig(), emb, target, loss, v, "pose", torch.ones(113))
    assert set(terms) == {"syn", "prior", "id", "edit", "inv", "recog"}
    assert torch.isfinite(total) and terms["syn"] == pytest.approx(0, abs=1e-8)
    _, only = pie_energy(rig, PIEConfig(terms="synthesis"), emb, target, loss, v, "pose",
                         torch.ones(113))
    assert set(only) == {"syn", "prior"}
    # the hierarchical optimisation: z, then z and the residual
    cfg = PIEConfig(latent_steps=6, extended_steps=3, edits_per_step=1, starts=4)
    emb2, history = embed(rig, target, rig.faces, cfg)
    assert [h["stage"] for h in history] == ["latent"] * 6 + ["extended"] * 3
    assert all(np.isfinite(h["energy"]) for h in history)
    assert float(emb2.residual.abs().sum()) > 0
    # fitted to the pixels alone, the face comes nearer the photo's
    pixels = embed(rig, target, rig.faces, dataclasses.replace(cfg, terms="synthesis",
                                                               latent_steps=20))[1]
    assert pixels[-1]["syn"] < 0.7 * pixels[0]["syn"]
    assert not emb2.z.requires_grad
    path = tmp_path / "e.pt"
    emb2.save(path, history)
    back = Embedding.load(path)
    torch.testing.assert_close(back.z, emb2.z)
    with torch.no_grad():
        assert emb2.images(rig).shape == (1, 3, 64, 64)
        assert emb2.edited(rig, rig.reader.read(latents(2, 7)), "light").shape == \
            (2, 3, 64, 64)
    direct = embed(rig, target, rig.faces, dataclasses.replace(cfg, hierarchical=False))[1]
    assert {h["stage"] for h in direct} == {"extended"}


def test_portrait_target_frames_a_photo(rig):
    """A photo whose landmarks sit where the generator draws them maps onto its frame."""
    reader = rig.reader
    gen = reader.view.framing
    lms = gen.to_photo(rig.faces.landmarks[0].astype(np.float64)) * 8  # a 512 px photo
    image = np.random.default_rng(0).uniform(0, 1, (512, 512, 3)).astype(np.float32)
    t = PortraitTarget.of(rig, image, lms)
    assert t.generated.shape == (1, 3, 64, 64) and t.generated.abs().max() <= 1
    assert t.view.shape == (1, 240, 240, 3)
    # the photo's landmarks land near the reader's own face's landmarks in the view
    err = np.abs(t.landmarks[0].numpy() - rig.faces.landmarks[0])[rig.faces.confidence[0] > 0]
    assert np.median(err) < 8


def test_bad_input(tmp_path):
    for bad in (dict(latent_steps=0, extended_steps=0), dict(terms="nope"),
                dict(edits_per_step=0), dict(starts=0)):
        with pytest.raises(ConfigError):
            PIEConfig(**bad).check()
    junk = tmp_path / "e.pt"
    torch.save({"other": 1}, junk)
    with pytest.raises(ConfigError, match="not a PIE embedding"):
        Embedding.load(junk)


def test_the_start_is_the_nearest_prior_face(rig):
    from mi_face.nets.pie import best_start

    cfg = PIEConfig(starts=5, seed=2)
    z = latents(5, 2)
    target = generated_target(rig, z[3:4])
    torch.testing.assert_close(best_start(rig, cfg, target), z[3:4])
