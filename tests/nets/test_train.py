"""Corpus generation, training, exact resume, evaluation, bad configs, and 2-process DDP."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mi_face.data.corpus import Corpora, Corpus, generate, shard_path
from mi_face.errors import ConfigError
from mi_face.nets.train import TrainConfig, load_checkpoint, train, training_batch

from .conftest import config, killed_and_resumed

ROOT = Path(__file__).resolve().parents[2]


def test_corpus_is_complete_and_resumable(corpus, tmp_path):
    c = Corpus(corpus)
    b = c.get([0, 5])
    assert b["images"].shape == (2, 64, 64, 3) and b["masks"].any()
    assert np.all(np.isfinite(b["images"]))
    # Resume: a damaged shard is re-rendered, a complete one is kept as it is.
    import shutil

    d = tmp_path / "c"
    shutil.copytree(corpus, d)
    shard_path(d, 1).write_bytes(b"broken")
    before = shard_path(d, 0).stat().st_mtime_ns
    generate(d, 6, "builtin", size=64, spp=4, shard_size=4, progress=lambda m: None)
    assert shard_path(d, 0).stat().st_mtime_ns == before
    assert np.array_equal(Corpus(d).get([5])["codes"], c.get([5])["codes"])
    with pytest.raises(ConfigError, match="other settings"):
        generate(d, 6, "builtin", size=96, spp=4, shard_size=4, progress=lambda m: None)


def test_a_multi_frame_corpus_shows_each_person_in_several_frames(tmp_path):
    d = tmp_path / "mf"
    generate(d, 6, "builtin", size=48, spp=2, shard_size=4, frames=2, renderer="raster",
             progress=lambda m: None)
    from mi_face.model.importers import load_model

    s = load_model("builtin").layout().slices()
    codes = Corpus(d).get(range(6))["codes"]
    for part, shared in (("alpha", True), ("beta", True), ("delta", False),
                         ("rotation", False), ("gamma", False)):
        same = [np.array_equal(codes[2 * p, s[part]], codes[2 * p + 1, s[part]])
                for p in range(3)]
        assert all(same) if shared else not any(same), part
    assert not np.array_equal(codes[0, s["alpha"]], codes[2, s["alpha"]])
    assert Corpus(d).manifest["frames"] == 2
    with pytest.raises(ConfigError, match="multiples of --frames"):
        generate(tmp_path / "odd", 5, "builtin", size=48, frames=2, progress=lambda m: None)


def test_a_corpus_grows_to_the_corpus_of_its_larger_size(corpus, tmp_path):
    d = tmp_path / "g"
    generate(d, 5, "builtin", size=64, spp=4, shard_size=4, progress=lambda m: None)
    assert len(Corpus(d)) == 5
    kept = shard_path(d, 0).stat().st_mtime_ns
    generate(d, 6, "builtin", size=64, spp=4, shard_size=4, progress=lambda m: None)
    grown, fresh = Corpus(d), Corpus(corpus)
    assert len(grown) == 6 and shard_path(d, 0).stat().st_mtime_ns == kept
    # The short last shard was re-rendered in full: the same images as a fresh run of 6.
    for key in ("codes", "images"):
        assert np.array_equal(grown.get(range(6))[key], fresh.get(range(6))[key])


def test_a_raster_corpus_shows_the_faces_of_the_path_traced_one(corpus, tmp_path):
    d = tmp_path / "r"
    generate(d, 6, "builtin", size=64, spp=4, shard_size=4, renderer="raster",
             progress=lambda m: None)
    raster, path = Corpus(d).get(range(6)), Corpus(corpus).get(range(6))
    # The same draws (faces, poses, lights, backgrounds), only the image formation differs.
    for key in ("codes", "landmarks", "confidence"):
        assert np.array_equal(raster[key], path[key]), key
    both = raster["masks"] & path["masks"]
    assert both.sum() > 0.8 * path["masks"].sum()
    diff = np.abs(raster["images"].astype(float) - path["images"])
    assert np.all(diff[~raster["masks"] & ~path["masks"]] == 0)  # the same background
    for i in range(6):  # the same light: the faces' mean colours agree (4 spp path noise)
        m = both[i]
        r, p = raster["images"][i][m].astype(float), path["images"][i][m].astype(float)
        assert np.allclose(r.mean(0), p.mean(0), rtol=0.1) and not np.array_equal(r, p)
    with pytest.raises(ConfigError, match="other settings"):
        generate(d, 6, "builtin", size=64, spp=4, shard_size=4, progress=lambda m: None)
    with pytest.raises(ConfigError, match="renderer"):
        generate(tmp_path / "x", 1, "builtin", renderer="mitsuba", progress=lambda m: None)
    # A manifest of an older mi_face (no renderer) is a path-traced corpus and resumes.
    m = json.loads((corpus / "manifest.json").read_text())
    del m["renderer"]
    old = tmp_path / "old"
    old.mkdir()
    (old / "manifest.json").write_text(json.dumps(m))
    generate(old, 1, "builtin", size=64, spp=4, shard_size=4, progress=lambda m: None)


def test_corpus_cache_keeps_shards_within_its_budget(corpus):
    whole = Corpus(corpus)
    whole.get([0, 4])
    assert len(whole._cache) == 2
    one = Corpus(corpus, cache_bytes=1)  # below one shard: keeps only the last one
    b = one.get([0, 4, 1])
    assert len(one._cache) == 1
    assert np.array_equal(b["codes"], whole.get([0, 4, 1])["codes"])
    several = Corpora([corpus, corpus])
    several.preload()  # every shard of every part, as far as the budget holds them
    shards = -(-len(whole) // whole.shard)
    assert [len(c._cache) for c in several.parts] == [shards, shards]


def test_a_checkpoint_of_another_encoder_is_refused(corpus, tmp_path):
    train(config(corpus, tmp_path / "g", steps=2, val_data=""), progress=lambda m: None)
    with pytest.raises(ConfigError, match="does not match"):
        train(config(corpus, tmp_path / "g", steps=3, val_data="", grid=2), resume=True,
              progress=lambda m: None)


def test_a_trained_encoder_loads_without_its_corpus(corpus, tmp_path):
    import shutil

    from mi_face.nets.train import load_encoder

    moved = tmp_path / "corpus"
    shutil.copytree(corpus, moved)
    train(config(moved, tmp_path / "e", steps=2, val_data=""), progress=lambda m: None)
    shutil.rmtree(moved)
    encoder, model, camera, _ = load_encoder(tmp_path / "e" / "checkpoint.pt")
    state = load_checkpoint(tmp_path / "e" / "checkpoint.pt")
    assert camera.width == 64 and not encoder.training
    assert model.layout().size == state["encoder"]["head.mean"].numel()
    del state["manifest"]
    torch.save(state, tmp_path / "old.pt")
    with pytest.raises(ConfigError, match="older mi_face"):
        load_encoder(tmp_path / "old.pt")


def test_corpora_read_as_one_and_train_together(corpus, tmp_path):
    other = tmp_path / "other"
    generate(other, 3, "builtin", size=64, spp=4, shard_size=2, seed=7, progress=lambda m: None)
    both = Corpora([corpus, other])
    assert len(both) == 9
    got = both.get([7, 0, 5, 6])  # any order, across the two
    a, b = Corpus(corpus), Corpus(other)
    for key in ("images", "codes", "landmarks", "confidence", "masks"):
        want = np.concatenate([b.get([1])[key], a.get([0])[key], a.get([5])[key],
                               b.get([0])[key]])
        assert np.array_equal(got[key], want), key
    out = train(config(corpus, tmp_path / "t", data=[str(corpus), str(other)], steps=2,
                       val_data=""), progress=lambda m: None)
    assert out["steps"] == 2
    small = tmp_path / "small"
    generate(small, 1, "builtin", size=48, spp=4, progress=lambda m: None)
    with pytest.raises(ConfigError, match="another size"):
        Corpora([corpus, small])


def test_train_resume_is_exact_and_eval_runs(corpus, tmp_path):
    # With the schedules and the augmentations, which resume must repeat too (the kill falls
    # after the photometric weight's stage).
    kw = dict(lr_schedule="cosine", mirror=True, shift=3, gain=0.2, landmarks=True,
              weight_schedule={"photo": [[2, 0.5]]}, supervised_identity=0.5,
              part_lr={"translation_z": 1.0})
    messages = []
    straight = train(config(corpus, tmp_path / "a", **kw), progress=messages.append)
    assert straight["steps"] == 4
    staged = [m for m in messages if "loss weights" in m]
    assert len(staged) == 1 and "step 3:" in staged[0] and "'photo': 0.5" in staged[0]
    b = killed_and_resumed(config(corpus, tmp_path / "b", **kw))
    a = load_checkpoint(tmp_path / "a" / "checkpoint.pt")
    assert a["step"] == b["step"] == 4
    # The same batches and vertex samples; parameters agree up to the rounding of parallel
    # (atomic) float reductions, which differs from run to run.
    for k, v in a["encoder"].items():
        if v.is_floating_point():
            assert torch.allclose(v, b["encoder"][k], rtol=1e-3, atol=1e-5), k
        else:
            assert torch.equal(v, b["encoder"][k]), k
    log = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == [1, 2, 3, 4]
    val = json.loads((tmp_path / "a" / "val.jsonl").read_text().splitlines()[-1])
    assert {"geometric_mm", "photometric", "landmark_px", "inference_ms", "identity_mm",
            "expression_mm", "identity_baseline_mm", "expression_baseline_mm",
            "blendshapes_off", "blendshapes_off_true", "depth_mm", "depth_baseline_mm"} <= set(val)
    # The depth baseline: how far the corpus' faces are from the mean code's 600 mm.
    from mi_face.model.importers import load_model

    z = Corpus(corpus).get([0, 1])["codes"][:, load_model("builtin").layout().slices()[
        "translation"].start + 2]
    assert val["depth_baseline_mm"] == pytest.approx(np.abs(z - 600.0).mean(), rel=1e-5)
    # part_lr set the depth's rate to the base rate (PART_LR: 0.005 of it).
    rates = {g["name"]: g["initial_lr"] for g in a["optimizer"]["param_groups"]}
    assert rates["translation_z"] == rates["backbone"] == pytest.approx(1e-3)
    assert (tmp_path / "a" / "curves.png").stat().st_size > 1000


def test_fine_tuning_starts_from_another_runs_encoder(corpus, tmp_path):
    train(config(corpus, tmp_path / "a", steps=2, val_data=""), progress=lambda m: None)
    start = tmp_path / "a" / "checkpoint.pt"
    # At a zero rate the fine-tune keeps the weights it started from (the batch-norm
    # statistics still move), so its head is the first run's head.
    train(config(corpus, tmp_path / "f", steps=1, val_data="", lr=0.0, init=str(start)),
          progress=lambda m: None)
    a, f = load_checkpoint(start), load_checkpoint(tmp_path / "f" / "checkpoint.pt")
    head = [k for k in a["encoder"] if k.startswith("head.parts")]
    assert head and all(torch.equal(a["encoder"][k], f["encoder"][k]) for k in head)
    assert any(a["encoder"][k].abs().sum() > 0 for k in head)
    with pytest.raises(ConfigError, match="no such checkpoint"):
        train(config(corpus, tmp_path / "m", steps=1, val_data="", init=str(tmp_path / "x")),
              progress=lambda m: None)
    with pytest.raises(ConfigError, match="does not match"):
        train(config(corpus, tmp_path / "g", steps=1, val_data="", grid=2, init=str(start)),
              progress=lambda m: None)


def test_training_lowers_the_loss(corpus, tmp_path):
    train(config(corpus, tmp_path / "t", steps=30, lr=3e-3, val_data="", batch_size=3),
          progress=lambda m: None)
    log = [json.loads(x)["loss"] for x in (tmp_path / "t" / "log.jsonl").read_text().splitlines()]
    assert np.mean(log[-5:]) < np.mean(log[:5])


def test_cosine_schedule_scales_every_group():
    from mi_face.nets.train import _set_learning_rate

    cfg = TrainConfig(data="x", steps=100, lr_schedule="cosine")
    opt = torch.optim.Adam([{"params": [torch.zeros(1, requires_grad=True)], "lr": 1.0,
                             "initial_lr": 1.0},
                            {"params": [torch.zeros(1, requires_grad=True)], "lr": 0.01,
                             "initial_lr": 0.01}])
    for step, f in ((0, 1.0), (50, 0.5), (100, 0.0)):
        _set_learning_rate(cfg, opt, step)
        assert [g["lr"] for g in opt.param_groups] == pytest.approx([f, 0.01 * f], abs=1e-12)


def test_supervised_identity_loss_skips_mirrored_images():
    from mi_face.nets.train import supervised_identity_loss

    alpha = slice(1, 4)
    truth = np.arange(12, dtype=np.float32).reshape(2, 6)
    codes = torch.from_numpy(truth.copy()).requires_grad_()
    codes.data[0, 1:4] += 2.0  # image 0 off by 2 in each identity coefficient
    codes.data[1, 1:4] += 1.0
    b = {"codes": truth}
    assert float(supervised_identity_loss(codes, b, alpha).detach()) == pytest.approx(2.5)
    b["mirrored"] = np.array([False, True])
    loss = supervised_identity_loss(codes, b, alpha)
    assert float(loss.detach()) == pytest.approx(4 / 2)
    loss.backward()  # d/dx of (x - t)^2 / 3 / 2 over image 0's identity only
    expected = np.zeros((2, 6), np.float32)
    expected[0, 1:4] = 2 * 2.0 / 3 / 2
    assert np.allclose(codes.grad.numpy(), expected)


def test_loss_weights_follow_the_weight_schedule():
    from mi_face.nets.train import loss_weights

    cfg = TrainConfig(data="x", landmarks=True, weights={"photo": 1.0, "land": 10.0},
                      weight_schedule={"photo": [[10, 0.5], [20, 0.1]], "reg": [[0, 1e-3]]})
    photo = [loss_weights(cfg, t).photo for t in (0, 9, 10, 19, 20, 1000)]
    assert photo == [1.0, 1.0, 0.5, 0.5, 0.1, 0.1]
    assert loss_weights(cfg, 0).reg == 1e-3 and loss_weights(cfg, 0).land == 10.0
    no_landmarks = dataclasses.replace(cfg, landmarks=False)
    assert loss_weights(no_landmarks, 30).land == 0.0


@pytest.mark.parametrize("text, message", [
    ('[train]\ndata = "x"\nweight_schedule = { photo = [[10, 0.5], [5, 0.1]] }\n',
     "weight_schedule.photo"),
    ('[train]\ndata = "x"\nweight_schedule = { photo = [[1.5, 0.5]] }\n', "weight_schedule"),
    ('[train]\ndata = "x"\nweight_schedule = { photo = 3 }\n', "weight_schedule"),
    ('[train]\ndata = "x"\nweight_schedule = { photo = [[1, nan]] }\n', "finite"),
    ('[train]\ndata = "x"\nweight_schedule = { shading = [[1, 0.5]] }\n', "unknown loss"),
    ('[train]\ndata = "x"\nsupervised_identity = -1.0\n', "supervised_identity"),
    ('[train]\ndata = "x"\nsupervised_identity = "a lot"\n', "supervised_identity"),
    ('[train]\ndata = "x"\nbatchsize = 3\n', "unknown setting"),
    ('[train]\noptimizer = "sgd"\ndata = "x"\n', "adam or adadelta"),
    ("[train\n", "not a valid config"),
    ('[train]\ndata = "x"\nlr_schedule = "step"\n', "lr_schedule"),
    ('[train]\ndata = "x"\ninput_size = 8\n', "input_size"),
    ('[train]\ndata = "x"\nshift = -2\n', "shift"),
    ('[train]\ndata = "x"\ngain = 1.5\n', "gain"),
    ('[train]\ndata = "x"\npart_lr = { nose = 1.0 }\n', "unknown part"),
    ('[train]\ndata = "x"\npart_lr = { translation_z = -1.0 }\n', "part_lr"),
    ('[train]\ndata = "x"\npart_lr = { translation_z = "fast" }\n', "part_lr"),
    ('[train]\ndata = "x"\npart_lr = { translation_z = true }\n', "part_lr"),
    ('[train]\ndata = "x"\npart_lr = 3\n', "part_lr must be dict, not int"),
    ('[train]\ndata = "x"\nweight_schedule = 3\n', "weight_schedule must be dict"),
    ('[train]\ndata = "x"\nsteps = "many"\n', "steps must be int, not str"),
    ('[train]\ndata = "x"\nnetwork = "gan"\n', "mofa or multilevel or fml"),
    ('[train]\ndata = "x"\nnetwork = "fml"\nmirror = true\n', "no mirroring"),
    ('[train]\ndata = "x"\nnetwork = "fml"\nencoder = "alexnet"\n', "resnet18"),
    ('[train]\ndata = "x"\nnetwork = "fml"\nweights = { photo = 1 }\n', "fml_weights"),
    ('[train]\ndata = "x"\nnetwork = "fml"\ngraph_nodes = 2\n', "graph_nodes"),
    ('[train]\ndata = "x"\nnetwork = "fml"\nidentity_features = "mid"\n',
     "identity_features must be branch or towers"),
    ('[train]\ndata = "x"\nfml_weights = { shading = 1 }\n', "unknown fml_weights"),
    ('[train]\ndata = "x"\nidentity_modes = -3\n', "identity_modes"),
    ('[train]\ndata = "x"\ngeometry_correctives = 0\n', "corrective sizes"),
    ('[train]\ndata = "x"\ncorrective_lr = { shape = 2 }\n', "unknown corrective_lr"),
    ('[train]\ndata = "x"\nfml_lr = { graph = 2 }\n', "unknown fml_lr"),
    ('[train]\ndata = "x"\nfml_lr = { identity = -1 }\n', "fml_lr values"),
    ('[train]\ndata = "x"\nvisibility = "yes"\n', "visibility must be bool"),
    ('[train]\ndata = "x"\nforeshortening = 1\n', "foreshortening must be bool"),
    ('[train]\ndata = "x"\ncorrective_weights = { smooth = -1 }\n', "corrective_weights"),
    ('[train]\ndata = "x"\nidentity_modes = 5\nsupervised_identity = 1.0\n',
     "supervised_identity"),
    ('[train]\ndata = "x"\nsteps = true\n', "steps must be int, not bool"),
    ('[train]\ndata = 3\n', "data must be str or list"),
    ('[train]\ndata = "x"\nmirror = 1\n', "mirror must be bool"),
    # issue 45: values that used to reach torch or numpy
    ('[train]\ndata = "x"\nlr = nan\n', "lr must be a finite number >= 0"),
    ('[train]\ndata = "x"\nlr = -1\n', "lr must be a finite number >= 0"),
    ('[train]\ndata = "x"\nseed = -1\n', "seed, samples and val_images"),
    ('[train]\ndata = "x"\nval_images = -1\n', "seed, samples and val_images"),
    ('[train]\ndata = "x"\nwidth = 0\n', "width must be >= 1"),
    ('[train]\ndata = "x"\nbatch_size = 1\n', "batch_size must be >= 2"),
    ('[train]\ndata = "x"\nnetwork = "fml"\ngrid = 1000\n', "grid must be 1..16"),
    ('train = 5\n', r"\[train\] must be a table"),
])
def test_bad_configs(tmp_path, text, message):
    p = tmp_path / "c.toml"
    p.write_text(text)
    with pytest.raises(ConfigError, match=message):
        TrainConfig.load(p)


def test_a_folder_without_a_corpus_is_refused(tmp_path):
    with pytest.raises(ConfigError, match="not a corpus"):
        train(TrainConfig(data=str(tmp_path), out=str(tmp_path / "o")), progress=lambda m: None)


def test_the_shares_of_a_distributed_batch_make_up_the_one_process_batch(corpus):
    # The augmentation is drawn for the whole batch before it is shared out, so two
    # processes together train on exactly the batch one process would.
    cfg = TrainConfig(data=str(corpus), batch_size=5, mirror=True, shift=3, gain=0.2, seed=4)
    c = Corpus(corpus)
    for step in (0, 7):
        whole = training_batch(cfg, c, step, 64)
        shares = [training_batch(cfg, c, step, 64, rank, 2) for rank in (0, 1)]
        assert len(shares[0]["images"]) == 3 and len(shares[1]["images"]) == 2
        for key, v in whole.items():
            assert np.array_equal(shares[0][key], v[0::2]), key
            assert np.array_equal(shares[1][key], v[1::2]), key
        assert whole["mirrored"].dtype == bool


@pytest.mark.slow
def test_distributed_data_parallel_two_processes(corpus, tmp_path):
    cfg = tmp_path / "ddp.toml"
    cfg.write_text(f'[train]\ndata = "{corpus}"\nout = "{tmp_path / "ddp"}"\nwidth = 8\n'
                   'batch_size = 4\nsteps = 3\nsamples = 200\ncheckpoint_every = 3\n')
    r = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2",
                        "--master_port", "29517", "-m", "mi_face.cli", "train", "--config",
                        str(cfg)], capture_output=True, text=True, timeout=600, cwd=ROOT,
                       env={**os.environ, "MI_FACE_THREADS": "1", "MI_FACE_TORCH_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-3000:]
    state = load_checkpoint(tmp_path / "ddp" / "checkpoint.pt")
    assert state["step"] == 3


def test_the_committed_ict_encoder_loads_and_predicts(ict_npz):
    """The encoder the README and the MoFA diagnostics point at loads from the tree alone."""
    from mi_face.nets.train import load_encoder

    path = ROOT / "benchmarks" / "results" / "mofa_ict_encoder_run_xz128k.pt"
    encoder, model, camera, cfg = load_encoder(path)
    assert (camera.width, camera.height) == (240, 240)
    assert cfg.part_lr == {"translation_z": 1.0}
    with torch.no_grad():
        code = encoder(torch.full((2, 3, 240, 240), 0.5))
    assert code.shape == (2, model.layout().size)
    assert torch.isfinite(code).all()


class _RunsCode:
    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


def test_a_checkpoint_that_would_run_code_is_refused(tmp_path):
    """Checkpoints load with weights_only: a crafted file's __reduce__ never runs."""
    from mi_face.nets.mesh.train import load_trained
    from mi_face.nets.train import load_encoder

    marker = tmp_path / "ran"
    bad = tmp_path / "checkpoint.pt"
    torch.save({"encoder": {}, "config": {}, "payload": _RunsCode(marker)}, bad)
    for load in (load_checkpoint, load_encoder, load_trained):
        with pytest.raises(ConfigError, match="refused: this .*checkpoint holds Python objects"):
            load(bad)
    assert not marker.exists()
    r = subprocess.run([sys.executable, "-m", "mi_face.cli", "eval", str(bad), str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "refused" in r.stderr and "Traceback" not in r.stderr
    assert not marker.exists()


def test_a_run_is_not_replaced_without_resume_or_overwrite(corpus, tmp_path):
    cfg = config(corpus, tmp_path / "r", steps=2, val_data="")
    train(cfg, progress=lambda m: None)
    ckpt = (tmp_path / "r" / "checkpoint.pt").read_bytes()
    log = (tmp_path / "r" / "log.jsonl").read_text()
    with pytest.raises(ConfigError, match="holds a training run.*--resume.*--overwrite"):
        train(dataclasses.replace(cfg, steps=1), progress=lambda m: None)
    assert (tmp_path / "r" / "checkpoint.pt").read_bytes() == ckpt
    assert (tmp_path / "r" / "log.jsonl").read_text() == log
    train(dataclasses.replace(cfg, steps=1), overwrite=True, progress=lambda m: None)
    assert load_checkpoint(tmp_path / "r" / "checkpoint.pt")["step"] == 1
    # a folder holding only the user's config.json is refused too (issue 45)
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "config.json").write_text("my notes")
    with pytest.raises(ConfigError, match=r"holds a training run \(config.json\)"):
        train(dataclasses.replace(cfg, out=str(mine)), progress=lambda m: None)
    assert (mine / "config.json").read_text() == "my notes"
