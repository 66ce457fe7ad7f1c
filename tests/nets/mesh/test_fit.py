"""The mesh-AE decoder as the shape model of fitting (through dr.wrap)."""

import numpy as np
import pytest
import torch

from mi_face.camera import Camera
from mi_face.data.synthetic import make_case
from mi_face.energy import LaneSampler
from mi_face.errors import ConfigError
from mi_face.fitting import OPT_WEIGHTS, Observation
from mi_face.fitting.problem import model_landmark_vertices
from mi_face.integrators.point import PointIntegrator
from mi_face.losses import image_tensor
from mi_face.nets.mesh.fit import AEShapeModel, _energy, fit_ae
from mi_face.nets.mesh.train import MeshAEConfig, train

CAM = Camera.from_fov(96, 96, 25)


@pytest.fixture(scope="module")
def shape(builtin, mesh_data, tmp_path_factory):
    _, path = mesh_data
    out = tmp_path_factory.mktemp("ae_fit") / "pca"
    train(MeshAEConfig(data=str(path), out=str(out), model="pca", latent=20),
          progress=lambda m: None)
    return AEShapeModel(out / "checkpoint.pt", builtin)


def test_decoded_vertices_reach_every_face_vertex(builtin, mesh_data, shape):
    ds, _ = mesh_data
    face = np.flatnonzero(builtin.regions["face"])
    at = np.searchsorted(face, ds.model_vertices)
    # a training mesh's own code decodes to that mesh on the kept vertices (PCA of a rank-20
    # set) and to a smooth interpolation between them elsewhere
    net, norm = shape.net, shape.norm
    with torch.no_grad():
        z = net.encode(norm(ds.vertices[:1]))[0]
        u = torch.linalg.solve_triangular(shape.L, (z - shape.mu)[:, None], upper=False)[:, 0]
        V = shape.vertices(u).numpy()
    assert V.shape == (len(face), 3) and np.isfinite(V).all()
    np.testing.assert_allclose(V[at], ds.vertices[0], atol=0.05)
    truth = builtin.mean_shape[face]
    assert np.linalg.norm(V - truth, axis=1).mean() < 10.0


def test_energy_gradient_matches_finite_differences(builtin, shape):
    case = make_case(builtin, CAM, np.random.default_rng(0), kind="raster")
    model = shape.face_model
    integ = PointIntegrator(model)
    lay = model.layout()
    x = torch.tensor(lay.join(case.code)[None], dtype=torch.float32)
    x[0, lay.slices()["alpha"]] = 0
    lanes = LaneSampler(np.arange(0, model.n_vertices, 7)).draw(
        1, model_landmark_vertices(model, case.confidence), case.landmarks[None],
        case.confidence[None])

    def E(u):
        return _energy(integ, CAM, lay, OPT_WEIGHTS, lanes, image_tensor(case.image),
                       shape.vertices(u).reshape(-1), x).sum()

    u = torch.zeros(shape.latent, requires_grad=True)
    (g,) = torch.autograd.grad(E(u), u)
    rng = np.random.default_rng(1)
    for _ in range(3):
        v = torch.from_numpy(rng.standard_normal(shape.latent).astype(np.float32))
        # The photometric term jumps where a vertex turns back-facing: central differences
        # agree once the step is below the distance to the nearest such change.
        errs = []
        for h in (0.004, 0.002, 0.001):
            with torch.no_grad():
                fd = float((E(h * v) - E(-h * v)) / (2 * h))
            errs.append(abs(fd - float(g @ v)) / max(abs(fd), 1e-4))
        assert min(errs) < 0.03, errs


def test_fit_lowers_the_energy(builtin, shape):
    case = make_case(builtin, CAM, np.random.default_rng(3), kind="raster")
    obs = Observation(case.image, case.landmarks, case.confidence.copy())
    x0 = builtin.layout().join(case.code)
    x0[builtin.layout().slices()["rotation"]] += 0.05
    res = fit_ae(shape, CAM, obs, x0, iterations=25, samples=800)
    assert np.mean(res.energies[-3:]) < 0.8 * np.mean(res.energies[:3])
    assert res.vertices.shape == (shape.face_model.n_vertices, 3)
    with pytest.raises(ConfigError, match="landmarks"):
        fit_ae(shape, CAM, Observation(case.image, None, None), x0, iterations=1)


def test_latent_of_inverts_vertices(shape):
    u = np.random.default_rng(0).standard_normal(shape.latent).astype(np.float32) * 0.5
    with torch.no_grad():
        V = shape.vertices(torch.from_numpy(u)).numpy()
    np.testing.assert_allclose(shape.latent_of(V), u, atol=1e-2)
