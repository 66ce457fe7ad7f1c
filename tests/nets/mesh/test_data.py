import numpy as np
import pytest

from mi_face.errors import ConfigError
from mi_face.nets.mesh.data import MeshDataset, face_mesh, generate


def test_generated_meshes_are_the_model_on_its_own_vertices(builtin, mesh_data):
    ds, _ = mesh_data
    assert len(ds) == 3 * (1 + builtin.n_exp)
    assert ds.label_names[0] == "neutral" and ds.label_names[1:] == tuple(builtin.exp_names)
    assert np.bincount(ds.labels).tolist() == [3] * (1 + builtin.n_exp)
    np.testing.assert_allclose(ds.template, builtin.mean_shape[ds.model_vertices], atol=1e-5)
    # every mesh is the linear model evaluated on the kept vertices
    i = int(np.flatnonzero(ds.labels == 1)[0])
    neutral = ds.vertices[ds.identities == ds.identities[i]][0]
    d = ds.vertices[i] - neutral
    e = builtin.exp_basis[0][ds.model_vertices]
    w = float((d * e).sum() / (e * e).sum())
    assert 0.3 <= w <= 1.0
    np.testing.assert_allclose(d, w * e, atol=1e-3)


def test_face_mesh_decimation_keeps_model_vertices(builtin):
    ids, tri = face_mesh(builtin, 8)
    face = np.flatnonzero(builtin.regions["face"])
    assert set(ids.tolist()) <= set(face.tolist())
    assert abs(len(ids) - len(face) / 8) < 10
    assert tri.max() == len(ids) - 1


def test_splits(mesh_data):
    ds, _ = mesh_data
    train, test = ds.interpolation_split()
    assert len(np.intersect1d(train, test)) == 0 and len(train) + len(test) == len(ds)
    assert abs(len(test) - 0.1 * len(ds)) <= 1
    train, test = ds.split("extrapolation:jawOpen")
    assert (ds.labels[test] == ds.label_index("jawOpen")).all()
    assert (ds.labels[train] != ds.label_index("jawOpen")).all()
    with pytest.raises(ConfigError, match="no expression"):
        ds.split("extrapolation:nope")
    with pytest.raises(ConfigError, match="unknown split"):
        ds.split("random")


def test_save_load_and_bad_files(mesh_data, tmp_path):
    ds, path = mesh_data
    back = MeshDataset.load(path)
    np.testing.assert_array_equal(back.vertices, ds.vertices)
    assert back.label_names == ds.label_names and back.source == ds.source
    with pytest.raises(ConfigError, match="no such"):
        MeshDataset.load(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    np.savez(bad, vertices=np.zeros((2, 3)))
    with pytest.raises(ConfigError, match="not a mesh dataset"):
        MeshDataset.load(bad)
    nan = tmp_path / "nan.npz"
    v = ds.vertices.copy()
    v[0, 0, 0] = np.nan
    np.savez(nan, **{**dict(np.load(path)), "vertices": v})
    with pytest.raises(ConfigError, match="finite"):
        MeshDataset.load(nan)


def test_pca_expression_models_get_one_random_class(builtin):
    from dataclasses import replace

    pca_model = replace(builtin, expression_kind="pca")
    ds = generate(pca_model, identities=2, intensities=2, decimation=16)
    assert ds.label_names == ("neutral", "random") and len(ds) == 6
