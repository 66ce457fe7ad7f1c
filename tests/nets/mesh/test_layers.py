import numpy as np
import pytest
import scipy.sparse as sp
import torch

from mi_face.geometry import adjacency
from mi_face.nets.mesh.layers import ChebConv, FeaStConv, Pool, scaled_laplacian

from .conftest import grid_mesh


@pytest.fixture(scope="module")
def graph():
    V, F = grid_mesh(5)
    return adjacency(F, len(V))


def test_scaled_laplacian_is_minus_normalised_adjacency(graph):
    L = scaled_laplacian(graph).toarray()
    d = graph.toarray().sum(1)
    np.testing.assert_allclose(L, -graph.toarray() / np.sqrt(np.outer(d, d)))
    assert np.abs(np.linalg.eigvalsh(L)).max() <= 1 + 1e-9      # spectrum in [-1, 1]


def test_chebconv_equals_the_dense_polynomial(graph):
    torch.manual_seed(0)
    conv = ChebConv(scaled_laplacian(graph), 3, 4, K=4).double()
    x = torch.randn(2, graph.shape[0], 3, dtype=torch.float64)
    L = scaled_laplacian(graph).toarray()
    T = [np.eye(len(L)), L]
    for _ in range(2, 4):
        T.append(2 * L @ T[-1] - T[-2])
    W = conv.weight.detach().numpy().reshape(4, 3, 4)
    want = sum(np.einsum("ij,bjf,fo->bio", T[k], x.numpy(), W[k]) for k in range(4))
    want += conv.bias.detach().numpy()
    np.testing.assert_allclose(conv(x).detach().numpy(), want, atol=1e-10)


def test_chebconv_matches_torch_geometric(graph):
    tg = pytest.importorskip("torch_geometric.nn")
    torch.manual_seed(0)
    ours = ChebConv(scaled_laplacian(graph), 3, 5, K=6).double()
    ref = tg.ChebConv(3, 5, K=6, normalization="sym").double()
    with torch.no_grad():
        for k, lin in enumerate(ref.lins):
            lin.weight.copy_(ours.weight[3 * k:3 * k + 3].T)
        ref.bias.copy_(ours.bias)
    A = graph.tocoo()
    edge_index = torch.from_numpy(np.vstack([A.row, A.col]).astype(np.int64))
    x = torch.randn(graph.shape[0], 3, dtype=torch.float64)
    np.testing.assert_allclose(ours(x[None])[0].detach().numpy(),
                               ref(x, edge_index, lambda_max=2.0).detach().numpy(), atol=1e-10)


def _feast_reference(conv, x):
    """001 eq. 1 written as loops over vertices and their one-ring (with a self loop)."""
    A = (graph_of(conv) + sp.eye(conv.nbr.shape[0])).tocsr()
    W, u, c, b = (t.detach().numpy() for t in (conv.weight, conv.u, conv.c, conv.bias))
    y = np.zeros((x.shape[0], x.shape[1], W.shape[2]))
    for bi in range(x.shape[0]):
        for i in range(x.shape[1]):
            nb = A.indices[A.indptr[i]:A.indptr[i + 1]]
            for j in nb:
                logits = u.T @ (x[bi, j] - x[bi, i]) + c
                q = np.exp(logits - logits.max())
                q /= q.sum()
                y[bi, i] += sum(q[m] * (x[bi, j] @ W[m]) for m in range(len(q))) / len(nb)
            y[bi, i] += b
    return y


def graph_of(conv):
    nbr, mask = conv.nbr.numpy(), conv.mask.numpy()[:, :, 0, 0]
    rows = np.repeat(np.arange(len(nbr)), nbr.shape[1])[mask.ravel() > 0]
    cols = nbr.ravel()[mask.ravel() > 0]
    A = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(len(nbr), len(nbr)))
    return A - sp.eye(len(nbr))


@pytest.mark.parametrize("c_in,c_out", [(3, 5), (6, 2)])
def test_feastconv_equals_the_equation(graph, c_in, c_out):
    torch.manual_seed(1)
    conv = FeaStConv(graph, c_in, c_out, M=4).double()
    with torch.no_grad():
        conv.c.normal_()
    x = torch.randn(2, graph.shape[0], c_in, dtype=torch.float64)
    np.testing.assert_allclose(conv(x).detach().numpy(), _feast_reference(conv, x.numpy()),
                               atol=1e-10)


@pytest.mark.parametrize("make", ["cheb", "feast", "pool"])
def test_layer_gradients_match_finite_differences(graph, make):
    torch.manual_seed(2)
    n = graph.shape[0]
    layer = {"cheb": lambda: ChebConv(scaled_laplacian(graph), 2, 3, K=3),
             "feast": lambda: FeaStConv(graph, 2, 3, M=3),
             "pool": lambda: Pool(sp.random(7, n, density=0.3, random_state=0))}[make]().double()
    x = torch.randn(2, n, 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(layer, (x,), eps=1e-6, atol=1e-6)
    names = [k for k, _ in layer.named_parameters()]
    if names:   # and with respect to every parameter, through a functional call

        def f(*ps):
            params = dict(zip(names, ps, strict=True))
            return torch.func.functional_call(layer, params, (x.detach(),))

        leaves = tuple(p.detach().clone().requires_grad_() for p in layer.parameters())
        assert torch.autograd.gradcheck(f, leaves, eps=1e-6, atol=1e-6)
