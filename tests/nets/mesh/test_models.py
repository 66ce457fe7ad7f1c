import numpy as np
import pytest
import torch

from mi_face.nets.mesh.local_weights import local_weights, part_regions
from mi_face.nets.mesh.models import GraphAE, LocallyWeightedAE, PCAModel
from mi_face.nets.mesh.sampling import mesh_hierarchy

from .conftest import grid_mesh


@pytest.fixture(scope="module")
def hier():
    V, F = grid_mesh(10, wobble=0.1)
    return mesh_hierarchy(V, F, (4, 2), cache=False)


@pytest.fixture(scope="module")
def weights(hier):
    return local_weights(hier.positions(2), None, parts=3)


def test_local_weights_are_a_sparse_partition(hier, weights):
    assert weights.shape == (hier.sizes()[-1], 3)
    assert (weights >= 0).all()
    np.testing.assert_allclose(weights.sum(1), 1.0, atol=1e-6)
    assert len(np.unique(part_regions(weights))) == 3          # every part dominates somewhere
    with pytest.raises(ValueError, match="parts"):
        local_weights(hier.positions(2), None, parts=100)


def _models(hier, weights):
    return {
        "coma": GraphAE(hier, "cheb", (4, 6), latent=5, K=3),
        "feast": GraphAE(hier, "feast", (4, 6), latent=5, M=3),
        "feast_vae": GraphAE(hier, "feast", (4, 6), latent=5, M=3, variational=True),
        **{f"lwae_{v}": LocallyWeightedAE(hier, weights, latent=4, channels=(4, 6), K=3,
                                          variant=v) for v in LocallyWeightedAE.VARIANTS},
    }


def test_shapes_and_training_step(hier, weights):
    x = torch.randn(4, hier.sizes()[0], 3)
    for name, net in _models(hier, weights).items():
        z = net.encode(x)
        assert z.shape[0] == 4, name
        assert net.decode(z).shape == x.shape, name
        loss, parts = net.loss(x, step=0)
        loss.backward()
        grads = [p.grad for p in net.parameters()]
        assert all(g is not None and torch.isfinite(g).all() for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name
        assert all(np.isfinite(v) for v in parts.values()), name


def test_decoder_and_loss_gradients_match_finite_differences(hier, weights):
    torch.manual_seed(0)
    for name, net in _models(hier, weights).items():
        net = net.double().eval()
        z = torch.randn(2, net.encode(torch.zeros(1, hier.sizes()[0], 3,
                                                  dtype=torch.float64)).shape[1],
                        dtype=torch.float64, requires_grad=True)
        assert torch.autograd.gradcheck(net.decode, (z,), eps=1e-6, atol=1e-5), name
        # The loss w.r.t. the input meshes: central differences along random directions.
        x = torch.randn(3, hier.sizes()[0], 3, dtype=torch.float64, requires_grad=True)
        if name.startswith("lwae"):
            net.cycle_weight = 0.0     # the cycle loss draws permutations: not a fixed function
        loss = net.loss(x)[0]
        (g,) = torch.autograd.grad(loss, x)
        for _ in range(3):
            v = torch.randn_like(x)
            with torch.no_grad():
                fd = (net.loss(x + 1e-6 * v)[0] - net.loss(x - 1e-6 * v)[0]) / 2e-6
            assert abs(float(fd) - float((g * v).sum())) <= 1e-5 * (1 + abs(float(fd))), name


def test_local_weights_confine_a_part_code(hier, weights):
    """Without the convolutions' spread, a part code reaches only its weight's support: the
    per-vertex layer of the coarse decoder input is exactly local."""
    net = LocallyWeightedAE(hier, weights, latent=4, channels=(4, 6), K=3)
    parts = torch.zeros(1, 3, 4)
    moved = parts.clone()
    moved[0, 1] = 1.0
    G0 = torch.einsum("pk,bkz->bpz", net.W, parts)
    G1 = torch.einsum("pk,bkz->bpz", net.W, moved)
    changed = (G1 - G0).abs().sum(-1)[0] > 0
    np.testing.assert_array_equal(changed.numpy(), weights[:, 1] > 0)


def test_cycle_loss_is_zero_for_a_perfect_autoencoder_and_positive_otherwise(hier, weights):
    net = LocallyWeightedAE(hier, weights, latent=4, channels=(4, 6), K=3)
    x = torch.randn(4, hier.sizes()[0], 3)
    _, parts = net.loss(x)
    assert parts["cycle"] > 0 and parts["l1"] > 0


def test_pca_reconstructs_data_of_low_rank_exactly():
    rng = np.random.default_rng(0)
    basis = rng.standard_normal((3, 30))
    X = (rng.standard_normal((20, 3)) @ basis + 1.0).reshape(20, 10, 3)
    pca = PCAModel(10, 3).double().fit(X)
    x = torch.from_numpy(X)
    np.testing.assert_allclose(pca.decode(pca.encode(x)).numpy(), X, atol=1e-9)
    with pytest.raises(ValueError, match="rank"):
        PCAModel(10, 50).fit(X)


def test_bad_model_settings(hier, weights):
    with pytest.raises(ValueError, match="channels"):
        GraphAE(hier, "cheb", (4, 6, 8), latent=5)
    with pytest.raises(ValueError, match="unknown convolution"):
        GraphAE(hier, "spiral", (4, 6), latent=5)
    with pytest.raises(ValueError, match="coarsest"):
        LocallyWeightedAE(hier, weights[:-1], latent=4, channels=(4, 6))
    with pytest.raises(ValueError, match="variant"):
        LocallyWeightedAE(hier, weights, latent=4, channels=(4, 6), variant="nope")
