import json
import pickle
import struct
import sys
import types

import numpy as np
import pytest

from mi_face.errors import ModelFileError
from mi_face.model import bfm, flame, ict, sfm
from mi_face.model.importers import import_model
from mi_face.model.landmark_files import read_landmark_indices
from mi_face.model.units import detect_units

from .synthetic import face_patch, landmarks_for, orthonormal_basis

V_MM, QUADS, TRIS = face_patch()
N = len(V_MM)


def centred(V, lm):
    return V - V[lm].mean(0)


# -- units ------------------------------------------------------------------------------------
@pytest.mark.parametrize("scale, unit", [(1, "mm"), (0.1, "cm"), (1e-3, "m"), (1e3, "um")])
def test_units_detected(scale, unit):
    assert detect_units(V_MM * scale) == unit


@pytest.mark.parametrize("scale", [5.0, 1e-4, 1e5])
def test_implausible_units_are_refused(scale):
    with pytest.raises(ModelFileError, match="fits no unit"):
        detect_units(V_MM * scale)


# -- BFM 2009 ---------------------------------------------------------------------------------
def write_bfm2009(path, k=4):
    import scipy.io

    pc = orthonormal_basis(3 * N, k)
    ev = np.array([[4000.0], [3000.0], [2000.0], [1000.0]])  # micrometres
    tex_pc = orthonormal_basis(3 * N, 2, seed=1)
    scipy.io.savemat(path, {
        "shapeMU": (V_MM * 1000.0).reshape(-1, 1), "shapePC": pc, "shapeEV": ev,
        "texMU": np.full((3 * N, 1), 128.0), "texPC": tex_pc, "texEV": np.array([[20.0], [10.0]]),
        "tl": TRIS + 1})
    return pc, ev


def test_bfm2009(tmp_path):
    p = tmp_path / "01_MorphableModel.mat"
    pc, ev = write_bfm2009(p)
    lm = landmarks_for(N)
    lp = tmp_path / "lm.json"
    lp.write_text(json.dumps(lm.tolist()))
    m = bfm.load_bfm2009(p, landmarks=lp)
    assert m.source_units == "um" and m.n_id == 4 and m.n_exp == 0 and m.n_alb == 2
    assert np.allclose(m.mean_shape, centred(V_MM, lm), atol=1e-3)
    assert np.allclose(m.id_sigma, ev.ravel() / 1000.0, rtol=1e-4)
    assert np.allclose(m.id_basis[0].ravel(), pc[:, 0] * 4.0, atol=1e-5)
    assert np.array_equal(m.landmarks, lm)
    # 128/255 sRGB decodes to 0.216 linear.
    assert np.allclose(m.albedo_mean, 0.2158, atol=1e-3)


def test_bfm2009_without_landmarks_and_bad_files(tmp_path):
    p = tmp_path / "m.mat"
    write_bfm2009(p)
    m = bfm.load_bfm2009(p)
    assert not m.landmarks_defined.any()
    import scipy.io

    bad = tmp_path / "bad.mat"
    scipy.io.savemat(bad, {"shapeMU": np.zeros((9, 1))})
    with pytest.raises(ModelFileError, match="missing"):
        bfm.load_bfm2009(bad)
    junk = tmp_path / "junk.mat"
    junk.write_bytes(b"\x00" * 50)
    with pytest.raises(ModelFileError, match="not a readable MATLAB"):
        bfm.load_bfm2009(junk)


# -- BFM 2017/2019 ------------------------------------------------------------------------------
def write_bfm2017(path, scaled=False):
    import h5py

    with h5py.File(path, "w") as f:
        for g, k, mean in (("shape", 3, V_MM.ravel()), ("color", 2, np.full(3 * N, 0.5)),
                           ("expression", 2, np.zeros(3 * N))):
            basis = orthonormal_basis(3 * N, k, seed=k)
            var = np.arange(k, 0, -1, dtype=float) ** 2
            if scaled:
                basis = basis * np.sqrt(var)
            f[f"{g}/model/mean"] = mean.astype(np.float32)
            f[f"{g}/model/pcaBasis"] = basis.astype(np.float32)
            f[f"{g}/model/pcaVariance"] = var.astype(np.float32)
            f[f"{g}/model/noiseVariance"] = np.float32(0.0)
        f["shape/representer/points"] = V_MM.T.astype(np.float32)
        f["shape/representer/cells"] = TRIS.T.astype(np.int32)


@pytest.mark.parametrize("scaled", [False, True])
def test_bfm2017(tmp_path, scaled):
    p = tmp_path / "model2019.h5"
    write_bfm2017(p, scaled)
    m = bfm.load_bfm2017(p)
    assert (m.n_id, m.n_exp, m.n_alb) == (3, 2, 2) and m.source_units == "mm"
    assert np.allclose(m.id_sigma, [3, 2, 1], rtol=1e-4)
    assert np.allclose(m.exp_sigma, [2, 1], rtol=1e-4)
    assert np.allclose(m.albedo_mean, 0.214, atol=1e-3)


def test_bfm2017_missing_group(tmp_path):
    import h5py

    p = tmp_path / "bad.h5"
    with h5py.File(p, "w") as f:
        f["shape/model/mean"] = np.zeros(3)
    with pytest.raises(ModelFileError, match="color"):
        bfm.load_bfm2017(p)
    with pytest.raises(ModelFileError, match="HDF5"):
        (tmp_path / "x.h5").write_bytes(b"nope")
        bfm.load_bfm2017(tmp_path / "x.h5")


# -- FLAME ----------------------------------------------------------------------------------------
def flame_arrays(k_shape=5, k_exp=3):
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(N, 3, k_shape + k_exp)) * 1e-3  # metres
    return {"v_template": V_MM / 1000.0, "f": TRIS.astype(np.uint32), "shapedirs": dirs,
            "posedirs": np.zeros((N, 3, 36)), "J_regressor": np.zeros((5, N)),
            "weights": np.ones((N, 5)) / 5, "kintree_table": np.zeros((2, 5), np.int64)}


def test_flame_pickle_with_chumpy_objects(tmp_path):
    arrays = flame_arrays()
    # Build fake chumpy classes, pickle with them, then remove them: the importer must not
    # need chumpy to read the file.
    ch_mod = types.ModuleType("chumpy.ch")

    class Ch:
        def __init__(self, x):
            self.x = x

        def __getstate__(self):
            return {"x": self.x, "_depends_on_deps": {}}

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    ch_mod.Ch = Ch
    sys.modules["chumpy"] = types.ModuleType("chumpy")
    sys.modules["chumpy.ch"] = ch_mod
    try:
        d = dict(arrays, shapedirs=Ch(arrays["shapedirs"]), v_template=Ch(arrays["v_template"]))
        p = tmp_path / "generic_model.pkl"
        p.write_bytes(pickle.dumps(d, protocol=2))
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]
    m = flame.load_flame(p, n_shape=5)
    assert m.source_units == "m" and (m.n_id, m.n_exp) == (5, 3)
    assert np.allclose(m.id_basis[0], arrays["shapedirs"][:, :, 0] * 1000, atol=1e-5)
    assert m.albedo_source.startswith("mi_face spectral")


class _RunsCode:
    """Unpickling this creates the marker file: what a crafted model file would do."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        import os

        return (os.system, (f"touch {self.marker}",))


def test_flame_pickle_that_would_run_code_is_refused(tmp_path):
    import scipy.sparse as sp

    marker = tmp_path / "ran"
    arrays = dict(flame_arrays(), J_regressor=sp.csc_matrix(np.eye(5, N)))
    ok = tmp_path / "generic_model.pkl"
    ok.write_bytes(pickle.dumps(arrays, protocol=2))
    assert flame.load_flame(ok, n_shape=5).n_id == 5  # numpy + scipy sparse are allowed
    bad = tmp_path / "crafted.pkl"
    bad.write_bytes(pickle.dumps(dict(arrays, payload=_RunsCode(marker)), protocol=2))
    with pytest.raises(ModelFileError, match="refused: the pickle names"):
        flame.load_flame(bad)
    assert not marker.exists()


def test_flame_npz_and_embedding_landmarks(tmp_path):
    p = tmp_path / "flame.npz"
    np.savez(p, **flame_arrays())
    emb = tmp_path / "landmark_embedding.npz"
    face_idx = np.arange(51) % len(TRIS)
    bary = np.tile([0.2, 0.7, 0.1], (51, 1))
    np.savez(emb, lmk_face_idx=face_idx, lmk_b_coords=bary)
    m = flame.load_flame(p, landmarks=emb, n_shape=5)
    assert np.all(m.landmarks[:17] == -1)
    assert np.array_equal(m.landmarks[17:], TRIS[face_idx, 1])


def test_flame_bad_files(tmp_path):
    p = tmp_path / "bad.pkl"
    p.write_bytes(b"not a pickle")
    with pytest.raises(ModelFileError, match="FLAME pickle"):
        flame.load_flame(p)
    p2 = tmp_path / "partial.npz"
    np.savez(p2, v_template=V_MM)
    with pytest.raises(ModelFileError, match="missing"):
        flame.load_flame(p2)


# -- Surrey / eos -------------------------------------------------------------------------------
def _matrix(a):
    a = np.atleast_2d(np.asarray(a, dtype=np.float32))
    if a.shape[0] == 1:
        a = a.T
    return struct.pack("<ii", *a.shape) + a.T.astype("<f4").tobytes()  # column-major


def _pca(mean, basis, eigen, tris):
    return (_matrix(mean) + _matrix(basis) + _matrix(eigen)
            + struct.pack("<Q", len(tris)) + tris.astype("<i4").tobytes())


def write_sfm(path, version=1, expression_blendshapes=None):
    basis = orthonormal_basis(3 * N, 3)
    eig = np.array([9.0, 4.0, 1.0])
    data = struct.pack("<I", version) + _pca(V_MM.ravel(), basis, eig, TRIS)
    data += _pca(np.full(3 * N, 0.4), orthonormal_basis(3 * N, 2, 1), np.array([0.01, 0.004]),
                 TRIS)
    uv = np.random.default_rng(0).uniform(size=(N, 2))
    data += struct.pack("<Q", N) + uv.astype("<f8").tobytes()
    if version >= 2:
        if expression_blendshapes is None:
            data += struct.pack("<?", False)
        else:
            data += struct.pack("<?i", True, 1) + _blendshapes(expression_blendshapes)
    path.write_bytes(data)
    return basis, eig


def _blendshapes(shapes):
    out = struct.pack("<Q", len(shapes))
    for name, delta in shapes:
        b = name.encode()
        out += struct.pack("<Q", len(b)) + b + _matrix(delta.ravel())
    return out


def test_sfm_v1_and_separate_blendshapes(tmp_path):
    p = tmp_path / "sfm_shape_3448.bin"
    basis, eig = write_sfm(p)
    bs = tmp_path / "expression_blendshapes_3448.bin"
    smile = np.random.default_rng(2).normal(size=(N, 3))
    bs.write_bytes(_blendshapes([("smile", smile), ("anger", -smile)]))
    lp = tmp_path / "ibug_to_sfm.txt"
    lp.write_text("[landmark_mappings]\n" + "\n".join(f"{k} = {k * 2}" for k in range(18, 69)))
    m = sfm.load_sfm(p, blendshapes=bs, landmarks=lp)
    assert (m.n_id, m.n_exp, m.n_alb) == (3, 2, 2)
    assert np.allclose(m.id_sigma, np.sqrt(eig), rtol=1e-4)
    assert m.exp_names == ("smile", "anger") and m.expression_kind == "blendshape"
    assert np.allclose(m.exp_basis[0], smile, atol=1e-5)
    assert m.landmarks[0] == -1 and m.landmarks[17] == 36
    assert m.uv is not None and m.uv.shape == (N, 2)


def test_sfm_v3_embedded_blendshapes(tmp_path):
    p = tmp_path / "sfm_v3.bin"
    delta = np.ones((N, 3))
    write_sfm(p, version=3, expression_blendshapes=[("open", delta)])
    m = sfm.load_sfm(p)
    assert m.exp_names == ("open",)


@pytest.mark.parametrize("cut", [3, 20, 1000])
def test_sfm_truncated(tmp_path, cut):
    p = tmp_path / "sfm.bin"
    write_sfm(p)
    data = p.read_bytes()
    p.write_bytes(data[:cut])
    with pytest.raises(ModelFileError, match="truncated"):
        sfm.load_sfm(p)


def test_sfm_bad_version(tmp_path):
    p = tmp_path / "x.bin"
    p.write_bytes(struct.pack("<I", 77) + b"\x00" * 64)
    with pytest.raises(ModelFileError, match="version"):
        sfm.load_sfm(p)


# -- ICT-FaceKit (user checkout layout, tiny) --------------------------------------------------
def _write_obj(path, V, quads=None):
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    if quads is not None:
        lines += [f"vt {u:.4f} {v:.4f}" for u, v in np.random.default_rng(0).uniform(
            size=(len(V), 2))]
        lines += ["f " + " ".join(f"{i + 1}/{i + 1}" for i in q) for q in quads]
    path.write_text("# test\n" + "\n".join(lines) + "\n")


def test_ict_directory_tiny(tmp_path):
    root = tmp_path / "FaceXModel"
    root.mkdir()
    V_cm = V_MM / 10.0
    _write_obj(root / "generic_neutral_mesh.obj", V_cm, QUADS)
    d0 = np.random.default_rng(0).normal(size=V_cm.shape) * 0.1
    _write_obj(root / "identity000.obj", V_cm + d0)
    _write_obj(root / "jawOpen.obj", V_cm + 0.5)
    lm = landmarks_for(N)
    (root / "vertex_indices.json").write_text(json.dumps(
        {"expressions": ["jawOpen", "mouthSmile_L"], "idx_to_landmark_verts": lm.tolist()}))
    m = ict.load_ict(tmp_path)  # the repository root holding FaceXModel/ also works
    assert m.source_units == "cm" and m.n_id == 1 and m.exp_names == ("jawOpen",)
    assert np.allclose(m.id_basis[0], d0 * 10, atol=1e-4)
    assert np.allclose(m.exp_basis[0], 5.0, atol=1e-4)
    assert len(m.triangles) == 2 * len(QUADS)
    _write_obj(root / "identity001.obj", V_cm[:-1])
    with pytest.raises(ModelFileError, match="vertices"):
        ict.load_ict(root)


def test_ict_directory_errors(tmp_path):
    with pytest.raises(ModelFileError, match="not an ICT-FaceKit"):
        ict.load_ict(tmp_path)
    with pytest.raises(ModelFileError, match="FaceXModel folder or the packed"):
        (tmp_path / "x.txt").write_text("hi")
        ict.load_ict(tmp_path / "x.txt")


# -- ICT-FaceKit (the shared data) ----------------------------------------------------------
def test_ict_packed_and_checkout_agree(ict_npz, shared_data):
    packed = ict.load_ict_npz(ict_npz, area="full")
    checkout = ict.load_ict_directory(shared_data / "ict-facekit" / "FaceXModel", area="full")
    assert packed.n_vertices == checkout.n_vertices == 9409
    assert np.allclose(packed.mean_shape, checkout.mean_shape, atol=1e-3)
    assert np.allclose(packed.id_basis[:5], checkout.id_basis, atol=1e-3)
    j = packed.exp_names.index("jawOpen")
    assert np.allclose(packed.exp_basis[j], checkout.exp_basis[checkout.exp_names.index(
        "jawOpen")], atol=1e-3)
    assert packed.source_units == "cm"
    assert np.array_equal(packed.landmarks, checkout.landmarks)


def test_ict_full_head(ict_npz):
    m = ict.load_ict_npz(ict_npz)
    assert (m.n_vertices, m.n_id, m.n_exp) == (26719, 100, 53)
    assert len(m.triangles) == 25836 * 2 + 548
    width = np.ptp(m.mean_shape[:, 0])
    assert 200 < width < 300  # a head in mm
    narrow = ict.load_ict_npz(ict_npz, area="narrow")
    assert narrow.n_vertices == 6706
    assert narrow.uv is not None


def test_ict_face_landmarks_are_plausible(ict_face):
    L = ict_face.mean_shape[ict_face.landmarks]
    assert L[36:48, 1].mean() > L[30, 1] > L[48:60, 1].mean() > L[8, 1]
    assert 55 < np.linalg.norm(L[36:42].mean(0) - L[42:48].mean(0)) < 75


# -- landmark files and the dispatcher ----------------------------------------------------------
def test_landmark_file_formats(tmp_path):
    lm = landmarks_for(N)
    (tmp_path / "a.json").write_text(json.dumps({"landmarks": lm.tolist()}))
    (tmp_path / "b.txt").write_text(" ".join(map(str, lm)))
    np.save(tmp_path / "c.npy", lm)
    for name in ("a.json", "b.txt", "c.npy"):
        assert np.array_equal(read_landmark_indices(tmp_path / name, N), lm)
    (tmp_path / "short.txt").write_text("1 2 3")
    with pytest.raises(ModelFileError, match="expected 68"):
        read_landmark_indices(tmp_path / "short.txt", N)
    (tmp_path / "big.txt").write_text(" ".join(["999999"] * 68))
    with pytest.raises(ModelFileError, match="outside"):
        read_landmark_indices(tmp_path / "big.txt", N)
    with pytest.raises(ModelFileError, match="no such"):
        read_landmark_indices(tmp_path / "none.txt", N)


def test_import_model_dispatch(tmp_path):
    with pytest.raises(ModelFileError, match="unknown model format"):
        import_model("obj", tmp_path)
    with pytest.raises(ModelFileError, match="no such"):
        import_model("bfm2009", tmp_path / "missing.mat")
    p = tmp_path / "m.mat"
    write_bfm2009(p)
    m = import_model("bfm2009", p, units="um")
    assert m.n_id == 4
    with pytest.raises(ModelFileError, match="unknown unit"):
        import_model("bfm2009", p, units="furlong")


def test_caches_are_sealed_and_rebuilt_when_changed(tmp_path, monkeypatch):
    """A cache file whose bytes changed after it was written (an edited or damaged array, a
    model with its mean shape scaled) is rebuilt, not used."""
    import numpy as np

    from mi_face.model import cache

    monkeypatch.setenv("MI_FACE_CACHE", str(tmp_path))
    calls = []

    def build():
        calls.append(1)
        return {"rows": np.arange(10)}

    a = cache.cached_arrays("texels_test", b"k", build)
    b = cache.cached_arrays("texels_test", b"k", build)
    assert len(calls) == 1 and np.array_equal(a["rows"], b["rows"])
    (path,) = [p for p in tmp_path.glob("texels_test_*.npz")]
    np.savez(path, rows=np.arange(10) + 10 ** 6)  # valid npz, out-of-range rows
    c = cache.cached_arrays("texels_test", b"k", build)
    assert len(calls) == 2 and np.array_equal(c["rows"], np.arange(10))
    path.with_name(path.name + ".b2").unlink()  # no seal: not trusted either
    cache.cached_arrays("texels_test", b"k", build)
    assert len(calls) == 3

    from mi_face.model.builtin import builtin_model

    small = builtin_model().truncated(2, 2, 2)
    models = []

    def build_model():
        models.append(1)
        return small

    cache.cached_model("m_test", ["x"], build_model)
    (mpath,) = list(tmp_path.glob("m_test_*.npz"))
    import dataclasses

    dataclasses.replace(small, mean_shape=small.mean_shape * 1.3).save(mpath)
    got = cache.cached_model("m_test", ["x"], build_model)
    assert len(models) == 2 and np.allclose(got.mean_shape, small.mean_shape)
