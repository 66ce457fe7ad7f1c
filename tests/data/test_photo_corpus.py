"""The real-photo corpus: framed crops with their landmarks, bad sources left out and counted,
resume after an interruption, and training reading it (mixed by weight with a rendered one)."""

import json

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.data.corpus import Corpus
from mi_face.data.images import write_png
from mi_face.data.landmarks2d import write_pts
from mi_face.data.photo_corpus import build
from mi_face.detect import Face
from mi_face.errors import ConfigError, LandmarkError


class NoFaces:
    name = "none"

    def detect(self, image):
        return []


@pytest.fixture(scope="module")
def photos(tmp_path_factory, builtin):
    """Five photos of synthetic faces of several sizes and places, each with its .pts."""
    from mi_face.data.synthetic import make_case

    d = tmp_path_factory.mktemp("photos")
    rng = np.random.default_rng(1)
    for k in range(5):
        W, H = 200 + 40 * k, 180
        case = make_case(builtin, Camera.from_fov(W, H, 25 + 5 * k), rng, kind="raster")
        write_png(d / f"p{k}.png", case.image)
        write_pts(d / f"p{k}.pts", case.landmarks)
    return d


def test_crops_are_framed_like_the_synthetic_faces(tmp_path, photos, builtin):
    from mi_face.data.framing import TRAINING_DEPTH_MM

    m = build([photos], tmp_path / "c", "builtin", NoFaces(), size=96, shard_size=2,
              progress=lambda s: None)
    assert m["images"] == 5 and m["renderer"] == "photos" and m["fov_y_deg"] == 25.0
    c = Corpus(tmp_path / "c")
    b = c.get(range(5))
    assert b["images"].shape == (5, 96, 96, 3) and np.isnan(b["codes"]).all()
    assert b["codes"].shape[1] == builtin.layout().size
    on = builtin.landmarks >= 0
    ref = Camera.from_fov(96, 96, 25).project_posed(
        builtin.mean_shape[builtin.landmarks[on]], np.zeros(3), [0, 0, TRAINING_DEPTH_MM])
    for pts in b["landmarks"]:  # centred and sized as the mean face at the corpus' pose
        np.testing.assert_allclose(pts[on].mean(0), ref.mean(0), atol=1e-3)
    assert 0.1 < b["masks"].mean() < 0.6


def test_bad_sources_are_left_out_and_counted(tmp_path, photos):
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "broken.jpg").write_bytes(b"\xff\xd8 not a jpeg")
    (junk / "broken.mp4").write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(300))
    (junk / "notes.txt").write_text("not an image")
    write_png(junk / "blank.png", np.full((120, 120, 3), 0.5, np.float32))
    msgs = []
    with pytest.raises(LandmarkError, match="no usable face in 3 source"):
        build([junk], tmp_path / "j", "builtin", NoFaces(), size=64, progress=msgs.append)
    assert sum("left out" in m for m in msgs) == 2
    assert not (tmp_path / "j" / "manifest.json").exists()
    m = build([junk, photos / "p0.png"], tmp_path / "k", "builtin", NoFaces(), size=64,
              progress=lambda s: None)
    assert m["images"] == 1 and m["counts"] == {"no_face": 1, "unreadable": 2, "cut_off": 0}
    with pytest.raises(ConfigError, match="no such file"):
        build([tmp_path / "nowhere"], tmp_path / "x", "builtin", NoFaces())


def test_interrupted_build_resumes_to_the_same_corpus(tmp_path, photos, monkeypatch):
    import mi_face.data.photo_corpus as pc

    whole = build([photos], tmp_path / "a", "builtin", NoFaces(), size=64, shard_size=2,
                  progress=lambda s: None)
    real_write = pc._write_shard
    calls = []

    def stop_after_two(*args):
        if len(calls) == 2:
            raise KeyboardInterrupt
        calls.append(1)
        real_write(*args)

    monkeypatch.setattr(pc, "_write_shard", stop_after_two)
    with pytest.raises(KeyboardInterrupt):
        build([photos], tmp_path / "b", "builtin", NoFaces(), size=64, shard_size=2,
              progress=lambda s: None)
    assert json.loads((tmp_path / "b" / "progress.json").read_text())["shards"] == 2
    monkeypatch.setattr(pc, "_write_shard", real_write)
    resumed = build([photos], tmp_path / "b", "builtin", NoFaces(), size=64, shard_size=2,
                    progress=lambda s: None)
    assert resumed["images"] == whole["images"] == 5
    a, b = Corpus(tmp_path / "a").get(range(5)), Corpus(tmp_path / "b").get(range(5))
    for key in ("images", "landmarks", "confidence", "masks"):
        np.testing.assert_array_equal(a[key], b[key])
    with pytest.raises(ConfigError, match="other sources"):
        build([photos / "p0.png"], tmp_path / "b", "builtin", NoFaces(), size=64,
              shard_size=2)


def test_detected_faces_and_training_mixes_by_weight(tmp_path, photos):
    from mi_face.data.corpus import Corpora
    from mi_face.nets.train import TrainConfig, weighted_indices

    class Fixed:
        """A detector that finds the face of the .pts files (read back) in every photo."""
        name = "fixed"

        def detect(self, image):
            from mi_face.data.landmarks2d import read_landmarks

            pts = read_landmarks(photos / "p0.pts")[0]
            lo, hi = pts.min(0), pts.max(0)
            return [Face(box=(*lo, *hi), score=1.0, landmarks=pts, confidence=np.ones(68))]

    only = tmp_path / "only"
    only.mkdir()
    write_png(only / "face.png", np.asarray(
        __import__("mi_face.data.images", fromlist=["read_image"]).read_image(
            photos / "p0.png")))
    m = build([only], tmp_path / "d", "builtin", Fixed(), size=64, progress=lambda s: None)
    assert m["images"] == 1 and m["detector"] == "fixed"
    build([photos], tmp_path / "e", "builtin", NoFaces(), size=64, progress=lambda s: None)
    both = Corpora([tmp_path / "d", tmp_path / "e"])
    cfg = TrainConfig(data=[str(tmp_path / "d"), str(tmp_path / "e")], data_weights=[3, 1],
                      batch_size=4)
    picks = np.concatenate([weighted_indices(cfg, s, both) for s in range(500)])
    assert (picks == 0).mean() == pytest.approx(0.75, abs=0.03)  # the one-face corpus: 3/4
    assert picks.max() == 5
    for bad in ([1], [1, -1], [0, 0]):
        with pytest.raises(ConfigError, match="data_weights"):
            TrainConfig(data=cfg.data, data_weights=bad).check()


def test_damaged_corpora_are_one_error(tmp_path, photos, builtin):
    """A garbage manifest, a truncated shard, a shard holding objects: one ConfigError each
    (`mi-face train` and `eval` print it as one line), never a traceback."""
    import shutil

    from mi_face.nets.evaluate import evaluate

    build([photos], tmp_path / "c", "builtin", NoFaces(), size=64, shard_size=8,
          progress=lambda s: None)
    bad = tmp_path / "bad_manifest"
    shutil.copytree(tmp_path / "c", bad)
    (bad / "manifest.json").write_text("garbage{")
    with pytest.raises(ConfigError, match="not readable JSON"):
        Corpus(bad)
    cut = tmp_path / "cut"
    shutil.copytree(tmp_path / "c", cut)
    data = (cut / "shard_00000.npz").read_bytes()
    (cut / "shard_00000.npz").write_bytes(data[: len(data) // 3])
    with pytest.raises(ConfigError, match="damaged"):
        Corpus(cut).get([0])
    objects = tmp_path / "objects"
    shutil.copytree(tmp_path / "c", objects)
    np.savez(objects / "shard_00000.npz", images=np.array([object()], dtype=object))
    with pytest.raises(ConfigError, match="damaged"):
        Corpus(objects).get([0])
    # an encoder of another image size, and a corpus without truth, are refused by eval
    with pytest.raises(ConfigError, match="reads 32x32"):
        evaluate(None, builtin, Camera.from_fov(32, 32, 25), Corpus(tmp_path / "c"))
    with pytest.raises(ConfigError, match="no true codes"):
        evaluate(None, builtin, Camera.from_fov(64, 64, 25), Corpus(tmp_path / "c"))


def test_a_batch_larger_than_the_corpus_is_refused(tmp_path, photos):
    from mi_face.nets.train import TrainConfig
    from mi_face.nets.train import build as build_run

    build([photos], tmp_path / "c", "builtin", NoFaces(), size=64, progress=lambda s: None)
    with pytest.raises(ConfigError, match="batch_size = 6, but the corpus has 5 images"):
        build_run(TrainConfig(data=str(tmp_path / "c"), batch_size=6))
