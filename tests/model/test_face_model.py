import numpy as np
import pytest

from mi_face.errors import ConfigError, ModelFileError
from mi_face.model.face_model import FaceModel


def tiny_model(**over) -> FaceModel:
    """A 5-vertex pyramid-free patch with 68 landmarks (indices may repeat)."""
    rng = np.random.default_rng(0)
    V = np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [10, 10, 0], [5, 5, 3.0]])
    F = np.array([[0, 1, 4], [1, 3, 4], [3, 2, 4], [2, 0, 4]])
    kw = dict(name="tiny", mean_shape=V, id_basis=rng.normal(size=(3, 5, 3)),
              exp_basis=rng.normal(size=(2, 5, 3)), albedo_mean=np.full((5, 3), 0.5),
              albedo_basis=0.01 * rng.normal(size=(2, 5, 3)), triangles=F,
              landmarks=np.arange(68) % 5, id_sigma=np.ones(3), exp_sigma=np.ones(2),
              albedo_sigma=np.ones(2), exp_names=("a", "b"),
              regions={"face": np.ones(5, bool), "skin": np.ones(5, bool)})
    kw.update(over)
    return FaceModel(**kw)


def test_shape_and_albedo_are_the_linear_model():
    m = tiny_model()
    a, d, b = np.array([1.0, -2, 0.5]), np.array([0.3, 0.1]), np.array([1.0, 2.0])
    V = m.shape(a, d)
    expect = m.mean_shape + np.einsum("k,knd->nd", a, m.id_basis) + np.einsum(
        "k,knd->nd", d, m.exp_basis)
    assert np.allclose(V, expect, atol=1e-5)
    assert np.allclose(m.albedo(b), m.albedo_mean + np.einsum("k,knd->nd", b, m.albedo_basis))
    assert np.allclose(m.shape(), m.mean_shape)


def test_shape_rejects_bad_coefficients():
    m = tiny_model()
    with pytest.raises(ValueError, match="alpha must have 3"):
        m.shape(np.zeros(4))
    with pytest.raises(ValueError, match="NaN"):
        m.shape(np.array([0, np.nan, 0]))


def test_arrays_are_read_only():
    m = tiny_model()
    with pytest.raises(ValueError):
        m.mean_shape[0, 0] = 1.0


@pytest.mark.parametrize("over, match", [
    (dict(triangles=np.array([[0, 1, 7]])), "triangle indices"),
    (dict(landmarks=np.arange(10)), "landmarks must be 68"),
    (dict(id_sigma=np.ones(2)), "id_sigma"),
    (dict(mean_shape=np.full((5, 3), np.nan)), "NaN"),
    (dict(albedo_mean=np.zeros((4, 3))), "albedo_mean"),
    (dict(exp_names=("only one",)), "exp_names"),
    (dict(regions={"face": np.ones(3, bool)}), "region"),
])
def test_inconsistent_models_are_rejected(over, match):
    with pytest.raises(ModelFileError, match=match):
        tiny_model(**over)


def test_save_load_round_trip(tmp_path):
    m = tiny_model()
    p = tmp_path / "m.npz"
    m.save(p)
    m2 = FaceModel.load(p)
    for k, v in m._arrays().items():
        if v is not None:
            assert np.array_equal(v, getattr(m2, k)), k
    assert m2.exp_names == m.exp_names and set(m2.regions) == {"face", "skin"}
    assert m2.info() == m.info()


def test_load_errors(tmp_path):
    with pytest.raises(ModelFileError, match="no such"):
        FaceModel.load(tmp_path / "missing.npz")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"this is not a zip file")
    with pytest.raises(ModelFileError, match="not an mi_face model"):
        FaceModel.load(junk)
    m = tiny_model()
    good = tmp_path / "good.npz"
    m.save(good)
    truncated = tmp_path / "trunc.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ModelFileError, match="corrupt"):
        FaceModel.load(truncated)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(ModelFileError, match="not an mi_face model"):
        FaceModel.load(other)


def test_newer_format_is_refused(tmp_path):
    import json

    m = tiny_model()
    p = tmp_path / "m.npz"
    m.save(p)
    with np.load(p) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["__meta__"]))
    meta["version"] = 99
    arrays["__meta__"] = np.array(json.dumps(meta))
    np.savez(p, **arrays)
    with pytest.raises(ModelFileError, match="newer"):
        FaceModel.load(p)


def test_restricted_reindexes(builtin):
    keep = np.flatnonzero(builtin.regions["face"])
    sub = builtin.restricted(keep)
    assert sub.n_vertices == len(keep)
    assert np.allclose(sub.mean_shape, builtin.mean_shape[keep])
    assert np.allclose(sub.mean_shape[sub.landmarks], builtin.mean_shape[builtin.landmarks])
    assert sub.triangles.max() < sub.n_vertices
    a = np.random.default_rng(0).normal(size=builtin.n_id)
    assert np.allclose(sub.shape(a), builtin.shape(a)[keep], atol=1e-4)
    cc = sub.contour_candidates
    assert cc.shape[0] == 17 and (cc >= 0).any()


def test_restricted_refuses_to_drop_landmarks(builtin):
    with pytest.raises(ValueError, match="landmarks"):
        builtin.restricted(np.arange(100))


def test_truncated_keeps_leading_modes(builtin):
    t = builtin.truncated(10, 5, 3)
    assert (t.n_id, t.n_exp, t.n_alb) == (10, 5, 3)
    assert t.layout().size == 10 + 5 + 3 + 33
    assert np.array_equal(t.id_basis, builtin.id_basis[:10])


def test_sample_respects_expression_kind(builtin):
    a, d, b = builtin.sample(0, expression_scale=0.5)
    assert builtin.expression_kind == "blendshape"
    assert d.min() >= 0 and d.max() <= 1 and (d == 0).any()
    assert a.shape == (builtin.n_id,) and b.shape == (builtin.n_alb,)
    m = tiny_model(expression_kind="pca")
    _, d, _ = m.sample(1, scale=1.0)
    assert d.shape == (2,)


def test_export_mesh_with_vertex_colours(tmp_path, builtin):
    """PLY and OBJ read back by an independent reader (trimesh): the vertices, the faces and
    the per-vertex sRGB colours of the albedo."""
    import trimesh

    from mi_face.data.color import linear_to_srgb8

    V = builtin.shape() + np.array([1.5, -2.0, 0.25])
    albedo = np.clip(builtin.albedo_mean * np.linspace(0.5, 1.5, builtin.n_vertices)[:, None],
                     0, 1)
    for ext in ("ply", "obj"):
        p = tmp_path / f"face.{ext}"
        builtin.export_mesh(p, V, albedo)
        mesh = trimesh.load(p, process=False)
        assert np.allclose(mesh.vertices, V, atol=1e-4)
        assert np.array_equal(mesh.faces, builtin.triangles)
        colours = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(int)
        assert np.abs(colours - linear_to_srgb8(albedo)).max() <= 1
        assert colours.std() > 0  # real per-vertex colours, not a constant
    with pytest.raises(ConfigError, match="ply"):
        builtin.export_mesh(tmp_path / "face.stl")


def test_info_lists_counts(builtin):
    info = builtin.info()
    assert info["vertices"] == builtin.n_vertices
    assert info["identity_modes"] == builtin.n_id and len(info["landmarks"]) == 68
    assert info["units"] == "mm"
