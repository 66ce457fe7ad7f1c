"""Animation exports: the Live Link Face CSV and the glTF animation, read back."""

import csv

import numpy as np
import pytest

from mi_face.camera import VIEW_FROM_OPENCV, Camera
from mi_face.model.animation import (
    LIVE_LINK_BLENDSHAPES,
    LIVE_LINK_POSE,
    Animation,
    arkit_columns,
    timecode,
    write_gltf,
    write_live_link_csv,
)

# ICT-FaceKit's 53 expression names (its ARKit-like rig)
ICT_NAMES = tuple(f"{b}_{s}" for b in (
    "browDown", "browInnerUp", "browOuterUp", "cheekPuff", "cheekSquint", "eyeBlink",
    "eyeLookDown", "eyeLookIn", "eyeLookOut", "eyeLookUp", "eyeSquint", "eyeWide",
    "mouthDimple", "mouthFrown", "mouthLowerDown", "mouthPress", "mouthSmile", "mouthStretch",
    "mouthUpperUp", "noseSneer") for s in "LR") + (
    "jawForward", "jawLeft", "jawOpen", "jawRight", "mouthClose", "mouthFunnel", "mouthLeft",
    "mouthPucker", "mouthRight", "mouthRollLower", "mouthRollUpper", "mouthShrugLower",
    "mouthShrugUpper")


def track(model, frames=5, seed=0) -> Animation:
    rng = np.random.default_rng(seed)
    return Animation(times=np.arange(frames) / 25.0, alpha=rng.standard_normal(model.n_id),
                     delta=rng.uniform(0, 1, (frames, model.n_exp)),
                     rotation=rng.uniform(-0.3, 0.3, (frames, 3)),
                     translation=np.array([[0, 0, 600.0]]) + rng.normal(0, 5, (frames, 3)),
                     fps=25.0)


def test_arkit_mapping_of_ict_names():
    M = arkit_columns(ICT_NAMES)
    assert M.shape == (52, len(ICT_NAMES))
    row = {n: i for i, n in enumerate(LIVE_LINK_BLENDSHAPES)}
    col = {n: i for i, n in enumerate(ICT_NAMES)}
    assert M[row["EyeBlinkLeft"], col["eyeBlink_L"]] == 1
    assert M[row["JawOpen"], col["jawOpen"]] == 1
    assert M[row["BrowInnerUp"], [col["browInnerUp_L"], col["browInnerUp_R"]]].tolist() == \
        [0.5, 0.5]
    assert not M[row["TongueOut"]].any()
    assert (M.sum(1) > 0).sum() == 51  # every ARKit shape but the tongue
    assert (M.sum(0) > 0).all()  # every ICT shape lands somewhere
    assert (M.sum(1) <= 1 + 1e-12).all()
    assert arkit_columns([f"pca{i:02d}" for i in range(40)]) is None


def test_timecode():
    assert timecode(0.0, 30) == "00:00:00:00.000"
    assert timecode(3725.5, 30) == "01:02:05:15.000"


def test_live_link_csv_layout(tmp_path, builtin):
    model = builtin.truncated(4, 3, 2)
    a = track(model)
    write_live_link_csv(tmp_path / "b.csv", model, a)
    rows = list(csv.reader(open(tmp_path / "b.csv")))
    names = list(model.exp_names) or [f"exp{i:03d}" for i in range(model.n_exp)]
    # the builtin's names are not ARKit's: its own after the two first columns
    assert rows[0][:2] == ["Timecode", "BlendShapeCount"]
    assert rows[0][2:] == names + list(LIVE_LINK_POSE)
    assert len(rows) == 1 + len(a.times)
    np.testing.assert_allclose([float(v) for v in rows[2][2:2 + model.n_exp]], a.delta[1],
                               atol=1e-6)
    pitch, yaw, roll = a.rotation[1]
    got = [float(v) for v in rows[2][2 + model.n_exp:5 + model.n_exp]]
    np.testing.assert_allclose(got, [yaw, pitch, roll], atol=1e-6)


def test_gltf_read_back_poses_the_fitted_mesh(tmp_path, builtin):
    pygltflib = pytest.importorskip("pygltflib")
    model = builtin.truncated(4, 3, 2)
    a = track(model)
    camera = Camera.from_fov(320, 240, 25.0)
    path = tmp_path / "a.glb"
    write_gltf(path, model, a, camera, colors=model.albedo(None))
    g = pygltflib.GLTF2().load(str(path))
    blob = g.binary_blob()

    def read(index, width):
        acc = g.accessors[index]
        view = g.bufferViews[acc.bufferView]
        dtype = np.uint32 if acc.componentType == 5125 else np.float32
        data = np.frombuffer(blob, dtype, acc.count * width, view.byteOffset)
        return data.reshape(acc.count, width) if width > 1 else data

    prim = g.meshes[0].primitives[0]
    base = read(prim.attributes.POSITION, 3)
    targets = [read(t["POSITION"], 3) for t in prim.targets]
    assert len(targets) == model.n_exp
    assert g.meshes[0].extras["targetNames"] == list(model.exp_names) or \
        len(g.meshes[0].extras["targetNames"]) == model.n_exp
    assert read(prim.indices, 1).max() < len(base)
    anim = g.animations[0]
    paths = {c.target.path: anim.samplers[c.sampler] for c in anim.channels}
    times = read(paths["weights"].input, 1)
    np.testing.assert_allclose(times, a.times - a.times[0], atol=1e-6)
    weights = read(paths["weights"].output, 1).reshape(len(times), model.n_exp)
    quats = read(paths["rotation"].output, 4)
    moves = read(paths["translation"].output, 3)
    from scipy.spatial.transform import Rotation

    for k in range(len(times)):
        local = base + np.tensordot(weights[k], np.stack(targets), 1)
        world = local @ Rotation.from_quat(quats[k]).as_matrix().T + moves[k]
        # glTF's frame is the view frame in metres: the fit's posed mesh as the camera saw it
        expect = a.posed(model, k) @ VIEW_FROM_OPENCV.T * 1e-3
        np.testing.assert_allclose(world, expect, atol=2e-6)
    cam = g.cameras[0].perspective
    assert cam.yfov == pytest.approx(np.radians(25.0)) and cam.aspectRatio == pytest.approx(4 / 3)


def test_live_link_csv_of_an_arkit_rig(tmp_path, ict_face):
    assert set(ict_face.exp_names) == set(ICT_NAMES)
    a = track(ict_face, frames=3)
    write_live_link_csv(tmp_path / "b.csv", ict_face, a)
    rows = list(csv.reader(open(tmp_path / "b.csv")))
    assert rows[0] == ["Timecode", "BlendShapeCount", *LIVE_LINK_BLENDSHAPES, *LIVE_LINK_POSE]
    assert rows[1][1] == "52" and rows[1][0] == "00:00:00:00.000"
    col = rows[0].index("JawOpen")
    jaw = list(ict_face.exp_names).index("jawOpen")
    assert float(rows[2][col]) == pytest.approx(a.delta[1][jaw], abs=1e-6)
