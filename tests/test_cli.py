"""End-to-end tests of the `mi-face` commands on small inputs."""

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from mi_face.cli import main


def run(*args, env=None):
    return subprocess.run([sys.executable, "-m", "mi_face.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600,
                          env={**os.environ, **(env or {})})


def test_doctor_json():
    r = run("doctor", "--json")
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["ok"] and d["variant"] in ("llvm_ad_rgb", "cuda_ad_rgb")
    if d["variant"] == "llvm_ad_rgb":
        assert int(d["llvm"]["version"].split(".")[0]) >= 16
    assert d["drjit_threads"] >= 1 and d["packages"]["mitsuba"]


def test_model_info_builtin(capsys, builtin):
    assert main(["model", "info", "builtin", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["vertices"] == builtin.n_vertices and len(info["landmarks"]) == 68
    assert main(["model", "info", "builtin"]) == 0
    assert "identity_modes" in capsys.readouterr().out


def test_model_import_ict_checkout_and_packed(tmp_path, shared_data, capsys):
    out = tmp_path / "m.npz"
    assert main(["model", "import", "ict", str(shared_data / "ict-facekit" / "FaceXModel"),
                 "-o", str(out)]) == 0
    assert main(["model", "info", str(out), "--json"]) == 0
    info = json.loads(capsys.readouterr().out.split("\n", 1)[1])
    assert info["vertices"] == 26719 and info["identity_modes"] == 5
    assert info["source_units"] == "cm" and info["units"] == "mm"
    assert info["landmarks"][:3] == [1225, 1888, 1052]
    out2 = tmp_path / "packed.npz"
    assert main(["model", "import", "ict", str(shared_data / "ict-facekit" /
                                               "ict_facekit_light.npz"),
                 "-o", str(out2), "--area", "full", "--json"]) == 0
    info2 = json.loads(capsys.readouterr().out)
    assert info2["vertices"] == 9409 and info2["identity_modes"] == 100
    assert info2["expression_modes"] == 53 and info2["triangles"] > 18000


def test_render_path_and_export(tmp_path, builtin):
    code = builtin.layout().default()
    code.rotation = np.radians([0, 30, 0])
    cp = tmp_path / "c.json"
    builtin.layout().save(code, cp)
    r = run("render", "--code", cp, "--size", 48, "--spp", 4, "-o", tmp_path / "img")
    assert r.returncode == 0, r.stderr
    from mi_face.data.images import read_image

    img = read_image(tmp_path / "img.exr")
    assert img.shape == (48, 48, 3) and img.max() > 0.05 and (tmp_path / "img.png").is_file()
    r = run("model", "export", "builtin", "-o", tmp_path / "face.ply", "--code", cp)
    assert r.returncode == 0 and (tmp_path / "face.ply").stat().st_size > 1000


def test_render_all_integrators_agree_in_the_mean(tmp_path, builtin):
    """point, raster and path of one face: same mask area and mean colour within noise."""
    from mi_face.data.images import read_image

    imgs = {}
    for kind in ("point", "raster", "path"):
        assert main(["render", "--integrator", kind, "--size", "64", "--spp", "16", "-o",
                     str(tmp_path / f"{kind}.exr")]) == 0
        imgs[kind] = read_image(tmp_path / f"{kind}.exr")
    masks = {k: v.sum(-1) > 0 for k, v in imgs.items()}
    both = masks["raster"] & masks["path"]
    assert abs(masks["raster"].mean() - masks["path"].mean()) < 0.02
    assert np.allclose(imgs["raster"][both].mean(0), imgs["path"][both].mean(0), rtol=0.05)
    assert abs(masks["point"].mean() - masks["raster"].mean()) < 0.1 * masks["raster"].mean()


def test_demo_small(tmp_path):
    r = run("demo", "-o", tmp_path / "demo", "--size", 48, "--spp", 2, "--samples", 1)
    assert r.returncode == 0, r.stderr
    summary = json.loads((tmp_path / "demo" / "summary.json").read_text())
    for f in summary["files"]:
        assert (tmp_path / "demo" / f).is_file()
    assert "wrote" in r.stdout


@pytest.mark.parametrize("args, code, message", [
    (["model", "info", "/nonexistent/model.npz"], 2, "no such model file"),
    (["model", "import", "bfm2009", "/nonexistent.mat", "-o", "x.npz"], 2, "no such file"),
    (["render", "--code", "/nonexistent.json", "-o", "x.png"], 2, "no such code file"),
    (["render", "--spp", "0", "-o", "x.png"], 2, "--spp"),
    (["render", "--envmap", "/nonexistent.hdr", "-o", "x.png"], 2, "no such image"),
])
def test_bad_input_gives_one_line_and_exit_code(args, code, message, tmp_path):
    r = run(*args)
    assert r.returncode == code
    assert message in r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_model_import_never_replaces_a_file_unasked(tmp_path):
    """The output is checked before the import's work: an existing file stays (issue 45)."""
    mine = tmp_path / "photo.npz"
    mine.write_text("mine")
    r = run("model", "import", "bfm2009", "/nonexistent.mat", "-o", mine)
    assert r.returncode == 2 and "exists; pass --overwrite" in r.stderr, r.stderr
    assert mine.read_text() == "mine"
    r = run("model", "import", "bfm2009", "/nonexistent.mat", "-o", mine, "--overwrite")
    assert r.returncode == 2 and "no such file" in r.stderr and mine.read_text() == "mine"


def test_corrupt_model_file(tmp_path):
    p = tmp_path / "bad.npz"
    p.write_bytes(b"PK\x03\x04garbage")
    r = run("model", "info", p)
    assert r.returncode == 2 and "corrupt" in r.stderr and "Traceback" not in r.stderr


def test_code_for_another_model_is_refused(tmp_path):
    from mi_face.code import CodeLayout

    layout = CodeLayout(3, 2, 1)
    layout.save(layout.default(), tmp_path / "c.json")
    r = run("render", "--code", tmp_path / "c.json", "-o", tmp_path / "x.png")
    assert r.returncode == 2 and "values" in r.stderr


def test_validate_quick(tmp_path):
    """The quick validation study end to end: numbers inside their physical ranges."""
    r = run("validate", "--quick", "--json", "-o", tmp_path / "v")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    s = res["sphere"]
    # Without occlusion, raster and path agree within Monte Carlo noise (4 sigma).
    assert all(abs(d) < 4 for d in s["ratio_in_noise_sigmas"]), s
    assert s["point_vs_closed_form_max_rel"] < 5e-3
    for m in res["sh_truncation"]:
        assert 0 < m["quadrature_rel_error_mean"] < 0.1
    rows = res["faces"][0]["rows"]
    assert [r_["yaw"] for r_ in rows] == [0, 60]
    # Turning the head hides more vertices behind the nose than backface culling can know.
    assert rows[1]["wrongly_visible_share"] > rows[0]["wrongly_visible_share"]
    assert all(0 <= r_["wrongly_hidden_share"] < 0.05 for r_ in rows)
    assert all(r_["point_vs_raster_rel_mean"] < 0.1 for r_ in rows)
    # Shadows only darken the path-traced face relative to the raster on average; the
    # transfer's shadows take most of that bias away, and the bounce gives some light back.
    for r_ in rows:
        plain, shadows = r_["raster_vs_path"]["face"], r_["raster_shadows_vs_path"]["face"]
        bounce = r_["raster_bounce_vs_path"]["face"]
        assert plain["signed"] > 0 and abs(shadows["rms"]) < plain["rms"]
        assert bounce["signed"] > shadows["signed"]
    for f in ("summary.md", "results.json", "sphere_raster_vs_path.png",
              "faces_builtin_yaw60_raster_vs_path.exr", *res["plots"]):
        assert (tmp_path / "v" / f).is_file(), f


@pytest.fixture(scope="module")
def fit_inputs(tmp_path_factory, builtin):
    """A path-traced face with exact landmarks, as PNG + .pts and EXR + JSON."""
    from mi_face.camera import Camera
    from mi_face.data.images import write_exr, write_png
    from mi_face.data.landmarks2d import write_pts
    from mi_face.data.synthetic import make_case

    d = tmp_path_factory.mktemp("fit")
    case = make_case(builtin, Camera.from_fov(96, 96, 25), np.random.default_rng(2), spp=16)
    write_png(d / "face.png", case.image)
    write_exr(d / "face.exr", case.image)
    write_pts(d / "face.pts", case.landmarks)
    (d / "face.json").write_text(json.dumps({"landmarks": case.landmarks.tolist()}))
    return d


def test_fit_end_to_end(tmp_path, fit_inputs):
    r = run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts",
            "--iterations", 2, "--stages", "landmarks,opt,path,refine", "--refine-iterations", 10,
            "--path-seconds", 1, "--path-spp", 2, "--samples", 500, "--foreshortening", "on",
            "-o", tmp_path / "out", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    assert summary["settings"]["opt"]["foreshortening"] is True
    assert [e["stage"] for e in summary["log"]] == ["landmarks", "opt", "path", "refine",
                                                    "total"]
    assert summary["settings"]["path"]["seconds"] == 1.0 and summary["log"][2]["iterations"] >= 1
    assert summary["log"][0]["landmark_rms_px"][0] < 2.0
    assert summary["settings"]["sigma_px"] == 2.0
    for f in summary["files"] + ["fit.json"]:
        assert (tmp_path / "out" / f).stat().st_size > 0, f
    from mi_face.data.images import read_image

    assert read_image(tmp_path / "out" / "face_raster.exr").max() > 0.05


def test_fit_two_images_with_json_landmarks(tmp_path, fit_inputs):
    r = run("fit", fit_inputs / "face.exr", fit_inputs / "face.png", "--landmarks",
            fit_inputs / "face.json", fit_inputs / "face.pts", "--stages", "landmarks,opt",
            "--iterations", 1, "--samples", 300, "--landmark-noise", 4, "-o", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "out" / "fit.json").read_text())["settings"]["sigma_px"] == 4.0
    assert (tmp_path / "out" / "face_0.code.json").is_file()
    assert (tmp_path / "out" / "face_1.code.json").is_file()


def test_fit_with_the_focal_length_fitted(tmp_path, fit_inputs):
    r = run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts",
            "--stages", "landmarks", "--fit-focal", "-o", tmp_path / "out", "--json")
    assert r.returncode == 0, r.stderr
    summary = json.loads(r.stdout)
    focal = summary["log"][0]
    assert focal["stage"] == "focal" and summary["settings"]["fit_focal"] is True
    assert summary["camera"]["fx"] == pytest.approx(focal["f_px"])
    assert focal["f0_px"] == pytest.approx(0.5 * 96 / np.tan(np.radians(12.5)))
    assert 8 <= focal["fov_y_deg"] <= 90
    assert [e["stage"] for e in summary["log"]] == ["focal", "landmarks", "total"]


@pytest.mark.parametrize("extra, message", [
    (["--landmarks"], "one landmark file per image"),
    (["--stages", "landmarks,fly"], "unknown stage"),
    (["--landmark-noise", "0"], "landmark noise must be a positive"),
    (["--landmark-noise", "nan"], "landmark noise must be a positive"),
    (["--samples", "-5"], "vertex samples per step must be a positive count"),
    (["--iterations", "two"], "--iterations: 'two' is not a valid value"),
    (["--face", "-1"], "--face picks a detected face"),
    (["--path-integrator", "path"], "the path stage's integrator must be one of"),
    (["--path-seconds", "0"], "the path stage needs a positive time budget"),
])
def test_fit_bad_input(tmp_path, fit_inputs, extra, message):
    args = ["fit", fit_inputs / "face.png", "-o", tmp_path / "o"]
    if extra[:1] == ["--landmarks"]:
        extra = ["--landmarks", fit_inputs / "face.pts", fit_inputs / "face.pts"]
    elif extra:
        extra = [*extra, "--landmarks", fit_inputs / "face.pts"]
    r = run(*args, *extra)
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_fit_landmark_file_errors(tmp_path, fit_inputs):
    bad = tmp_path / "bad.pts"
    bad.write_text("version: 1\nn_points: 3\n{\n1 2\n3 4\n5 6\n}\n")
    r = run("fit", fit_inputs / "face.png", "--landmarks", bad, "-o", tmp_path / "o")
    assert r.returncode == 2 and "expected 68 landmarks" in r.stderr
    far = tmp_path / "far.txt"
    np.savetxt(far, np.full((68, 2), 5000.0))
    r = run("fit", fit_inputs / "face.png", "--landmarks", far, "-o", tmp_path / "o")
    assert r.returncode == 2 and "outside" in r.stderr


def test_bench_fit_tiny(tmp_path):
    r = run("bench", "fit", "--cases", 1, "--size", 96, "--spp", 8, "--iterations", 1,
            "--samples", 300, "--sh-only", "--appearance", "detailed", "--albedo-detail", 4,
            "--foreshortening", "on", "--stages", "landmarks,opt,refine", "-o", tmp_path,
            "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)[0]
    s = res["summary"]["exact"]
    assert s["baseline_mm"][0] > 0 and set(s) >= {"landmarks", "opt", "refine"}
    assert res["appearance"] == "detailed" and res["settings"]["opt"]["albedo_detail"] == 4
    opt = res["settings"]["opt"]
    assert opt["foreshortening"] is True and opt["iterations"] == 1 and opt["samples"] == 300
    assert (tmp_path / "fit_builtin_detail_foreshortening-on_albedo-detail-4_iterations-1_"
            "samples-300_stages-landmarks+opt+refine.json").is_file()


def test_corpus_train_resume_eval_and_fit_init(tmp_path, fit_inputs):
    corpus = tmp_path / "corpus"
    r = run("corpus", "-o", corpus, "--images", 4, "--size", 96, "--spp", 4, "--shard-size", 2)
    assert r.returncode == 0, r.stderr
    cfg = tmp_path / "train.toml"
    cfg.write_text(f'[train]\ndata = "{corpus}"\nout = "{tmp_path / "run"}"\nwidth = 8\n'
                   'batch_size = 2\nsteps = 4\nsamples = 300\ncheckpoint_every = 2\n')
    r = run("train", "--config", cfg, "--steps", 2)
    assert r.returncode == 0, r.stderr
    r = run("train", "--config", cfg, "--resume")
    assert r.returncode == 0 and "resumed" in r.stdout, r.stdout + r.stderr
    ckpt = tmp_path / "run" / "checkpoint.pt"
    r = run("eval", ckpt, corpus, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["images"] == 4 and res["geometric_mm"] > 0 and res["inference_ms"] > 0
    r = run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts", "--init",
            ckpt, "--stages", "landmarks,opt", "--iterations", 1, "--samples", 300,
            "-o", tmp_path / "f")
    assert r.returncode == 0, r.stderr
    # A photo of another size than the encoder's: the face is framed for it (an encoder's
    # 96x96 image size no longer refuses a 192x160 photo), with --each as well.
    from mi_face.data.images import read_image, write_png
    from mi_face.data.landmarks2d import read_landmarks, write_pts

    big = np.zeros((160, 192, 3), np.float32)
    big[20:116, 60:156] = read_image(fit_inputs / "face.png")
    write_png(tmp_path / "big.png", big)
    write_pts(tmp_path / "big.pts", read_landmarks(fit_inputs / "face.pts")[0] + [60, 20])
    for each in ([], ["--each"]):
        r = run("fit", *each, tmp_path / "big.png", "--landmarks", tmp_path / "big.pts",
                "--init", ckpt, "--stages", "landmarks", "-o", tmp_path / f"big{len(each)}")
        assert r.returncode == 0, r.stderr
    r = run("eval", tmp_path / "nope.pt", corpus)
    assert r.returncode == 2 and "no such checkpoint" in r.stderr
    r = run("eval", ckpt, corpus, "--images", 0)  # was NaN for every measure, exit 0
    assert r.returncode == 2 and "at least 1" in r.stderr
    # The encoder alone: the same predictions, a fraction of the size, no resuming from it.
    enc = tmp_path / "encoder.pt"
    r = run("export-encoder", ckpt, "-o", enc)
    assert r.returncode == 0 and enc.stat().st_size < 0.5 * ckpt.stat().st_size, r.stderr
    r = run("eval", enc, corpus, "--json")
    assert r.returncode == 0 and json.loads(r.stdout)["geometric_mm"] == res["geometric_mm"]
    shutil.copy(enc, tmp_path / "run" / "checkpoint.pt")
    r = run("train", "--config", cfg, "--resume")
    assert r.returncode == 2 and "cannot resume" in r.stderr and "Traceback" not in r.stderr
    # Fine-tuning the trained encoder on a raster corpus (the thesis' synthetic setting), from
    # the exported encoder that now stands in the run's checkpoint.
    raster = tmp_path / "raster"
    r = run("corpus", "-o", raster, "--images", 2, "--size", 96, "--renderer", "raster")
    assert r.returncode == 0, r.stderr
    assert json.loads((raster / "manifest.json").read_text())["renderer"] == "raster"
    tune = tmp_path / "tune.toml"
    tune.write_text(f'[train]\ndata = "{raster}"\nout = "{tmp_path / "tuned"}"\nwidth = 8\n'
                    f'batch_size = 2\nsteps = 1\nsamples = 300\ninit = "{ckpt}"\n')
    r = run("train", "--config", tune)
    assert r.returncode == 0 and "initialised from" in r.stdout, r.stdout + r.stderr


def test_multilevel_train_eval_and_fit_init(tmp_path, fit_inputs):
    corpus = tmp_path / "corpus"
    r = run("corpus", "-o", corpus, "--images", 2, "--size", 96, "--renderer", "raster")
    assert r.returncode == 0, r.stderr
    cfg = tmp_path / "train.toml"
    cfg.write_text(f'[train]\ndata = "{corpus}"\nout = "{tmp_path / "run"}"\nwidth = 8\n'
                   'batch_size = 2\nsteps = 2\nsamples = 300\nnetwork = "multilevel"\n'
                   'identity_modes = 5\npretrain_steps = 1\ngeometry_correctives = 4\n'
                   'reflectance_correctives = 4\ncorrective_weights = { smooth = 1e4 }\n')
    r = run("train", "--config", cfg)
    assert r.returncode == 0 and "both levels" in r.stdout, r.stdout + r.stderr
    ckpt = tmp_path / "run" / "checkpoint.pt"
    r = run("eval", ckpt, corpus, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["geometric_final_mm"] > 0 and "photometric_final" in res
    r = run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts", "--init",
            ckpt, "--iterations", 1, "--samples", 300, "-o", tmp_path / "f", "--json")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "f" / "fit.json").is_file()
    bad = tmp_path / "bad.toml"
    bad.write_text(cfg.read_text().replace("smooth = 1e4", "smoothness = 1e4"))
    r = run("train", "--config", bad)
    assert r.returncode == 2 and "unknown corrective_weights" in r.stderr, r.stderr


def test_fml_corpus_train_eval_and_fit_init(tmp_path, fit_inputs):
    corpus = tmp_path / "corpus"
    r = run("corpus", "-o", corpus, "--images", 4, "--size", 96, "--renderer", "raster",
            "--frames", 2, "--shard-size", 4)
    assert r.returncode == 0 and "(2 people)" in r.stdout, r.stdout + r.stderr
    cfg = tmp_path / "train.toml"
    cfg.write_text(f'[train]\ndata = "{corpus}"\nout = "{tmp_path / "run"}"\nwidth = 8\n'
                   'batch_size = 2\nsteps = 2\nsamples = 300\nnetwork = "fml"\n'
                   'graph_nodes = 40\nidentity_dims = 4\nappearance_dims = 4\n'
                   'landmarks = true\n')
    r = run("train", "--config", cfg)
    assert r.returncode == 0, r.stdout + r.stderr
    ckpt = tmp_path / "run" / "checkpoint.pt"
    r = run("eval", ckpt, corpus, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["frames"] == 2 and res["geometric_single_mm"] > 0
    r = run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts", "--init",
            ckpt, "--iterations", 1, "--samples", 300, "-o", tmp_path / "f")
    assert r.returncode == 0, r.stderr
    r = run("corpus", "-o", tmp_path / "odd", "--images", 3, "--frames", 2)
    assert r.returncode == 2 and "multiples of --frames" in r.stderr


def test_mesh_ae_data_train_resume_eval_sample_interpolate(tmp_path):
    data = tmp_path / "meshes.npz"
    r = run("mesh-ae", "data", "--identities", 2, "--intensities", 1, "--decimation", 16,
            "-o", data)
    assert r.returncode == 0 and "36 meshes" in r.stdout, r.stdout + r.stderr
    cfg = tmp_path / "ae.toml"
    cfg.write_text(f'[mesh_ae]\ndata = "{data}"\nout = "{tmp_path / "lwae"}"\nmodel = "lwae"\n'
                   'latent = 4\nchannels = [4, 8]\nratios = [4, 4]\nbatch_size = 8\n'
                   'epochs = 2\ncheckpoint_every = 2\n')
    r = run("mesh-ae", "train", "--config", cfg, "--epochs", 1)
    assert r.returncode == 0 and "test:" in r.stdout, r.stdout + r.stderr
    r = run("mesh-ae", "train", "--config", cfg, "--resume", "--json")
    assert r.returncode == 0 and "resumed" in r.stderr, r.stderr
    assert json.loads(r.stdout)["steps"] == 8
    ckpt = tmp_path / "lwae" / "checkpoint.pt"
    r = run("mesh-ae", "eval", ckpt, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["model"] == "lwae" and res["mean_mm"] > 0 and res["n_test"] == 4
    r = run("mesh-ae", "sample", ckpt, "-n", 2, "-o", tmp_path / "s")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "s" / "samples.png").is_file()
    assert len(list((tmp_path / "s").glob("sample_*.ply"))) == 2
    r = run("mesh-ae", "interpolate", ckpt, "--steps", 3, "-o", tmp_path / "i")
    assert r.returncode == 0 and "part 3:" in r.stdout, r.stdout + r.stderr
    rep = json.loads((tmp_path / "i" / "locality.json").read_text())
    assert len(rep["parts"]) == 4 and (tmp_path / "i" / "interpolation.png").is_file()
    for args, message in ((["eval", tmp_path / "none.pt"], "no such mesh-AE checkpoint"),
                          (["interpolate", ckpt, "--source", 99, "-o", tmp_path / "j"],
                           "test-mesh numbers below 4"),
                          # issue 45: bounds and ranges checked before any work
                          (["interpolate", ckpt, "--part", 99, "-o", tmp_path / "j"],
                           "--part must be a part number below 4"),
                          (["interpolate", ckpt, "--steps", 0, "-o", tmp_path / "j"],
                           "--steps must be 2..1000"),
                          (["sample", ckpt, "-n", 100000, "-o", tmp_path / "j"], "-n must be"),
                          (["sample", ckpt, "-n", 0, "-o", tmp_path / "j"], "-n must be"),
                          (["data", "--identities", 0, "-o", tmp_path / "d.npz"],
                           "--identities and --intensities"),
                          (["data", "--identity-scale", "nan", "-o", tmp_path / "d.npz"],
                           "--identity-scale must be a positive"),
                          (["data", "--decimation", "1e9", "-o", tmp_path / "d.npz"],
                           "--decimation must be 1..64"),
                          (["train", "--config", tmp_path / "none.toml"], "no such config")):
        r = run("mesh-ae", *args)
        assert r.returncode == 2 and message in r.stderr, r.stderr
        assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_bench_fit_raster_cases(tmp_path):
    r = run("bench", "fit", "--cases", 1, "--size", 96, "--iterations", 1, "--samples", 300,
            "--renderer", "raster", "-o", tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)[0]
    assert res["renderer"] == "raster"
    assert (tmp_path / "fit_builtin_raster_iterations-1_samples-300.json").is_file()
    assert res["summary"]["exact"]["opt"]["photometric"] < \
        res["summary"]["exact"]["landmarks"]["photometric"]


# -- nothing lost, nothing silent (outputs, degenerate input) ------------------------------
def _one_line_error(r, message, code=2):
    assert r.returncode == code, (r.returncode, r.stderr[-2000:])
    assert message in r.stderr, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_fit_refuses_a_folder_with_an_earlier_fit_unless_overwrite(tmp_path, fit_inputs):
    args = ("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts", "--stages",
            "landmarks", "-o", tmp_path / "out")
    assert run(*args).returncode == 0
    before = sorted(p.name for p in (tmp_path / "out").iterdir())
    _one_line_error(run(*args), "already holds files")
    r = run(*args, "--overwrite")
    assert r.returncode == 0, r.stderr
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no temporaries, no lock


def test_fit_checks_its_output_before_the_work(tmp_path, fit_inputs):
    f = tmp_path / "taken"
    f.write_text("a file")
    _one_line_error(run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts",
                        "-o", f), "is a file, not a folder")
    _one_line_error(run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts",
                        "-o", "/proc/mi_face_fit"), "cannot")


@pytest.mark.parametrize("pts, message", [
    (lambda p: np.repeat(p[:1], 68, 0), "degenerate"),
    (lambda p: np.stack([np.linspace(10, 80, 68), np.full(68, 40.0)], 1), "degenerate"),
    (lambda p: p[np.random.default_rng(0).permutation(68)], "do not look like a face"),
])
def test_fit_refuses_landmarks_no_face_makes(tmp_path, fit_inputs, pts, message):
    from mi_face.data.landmarks2d import read_landmarks, write_pts

    good, _ = read_landmarks(fit_inputs / "face.pts")
    write_pts(tmp_path / "bad.pts", pts(good))
    _one_line_error(run("fit", fit_inputs / "face.png", "--landmarks", tmp_path / "bad.pts",
                        "-o", tmp_path / "out"), message)
    assert not (tmp_path / "out").exists()


def test_fit_leaves_out_far_outliers_and_stays_plausible(tmp_path, fit_inputs, builtin):
    from mi_face.data.landmarks2d import read_landmarks, write_pts

    good, _ = read_landmarks(fit_inputs / "face.pts")
    bad = good.copy()
    bad[20:30] += 5000.0  # ten of 68 points far outside the image
    write_pts(tmp_path / "bad.pts", bad)
    r = run("fit", fit_inputs / "face.png", "--landmarks", tmp_path / "bad.pts", "--stages",
            "landmarks", "-o", tmp_path / "out", "--json")
    assert r.returncode == 0, r.stderr
    log = json.loads(r.stdout)["log"][0]
    assert log["landmarks_left_out"][0] == list(range(20, 30))
    assert log["landmark_rms_px"][0] < 2.0
    code = builtin.layout().load(tmp_path / "out" / "face.code.json")
    assert np.abs(code.alpha).max() < 5


@pytest.mark.parametrize("part, value, message", [
    ("translation", [0.0, 0.0, -600.0], "behind the camera"),
    ("translation", [0.0, 0.0, 1.0], "nearer than"),
    ("alpha", 1e30, "prior standard deviations"),
    ("translation", [5000.0, 0.0, 600.0], "outside the image"),
])
def test_render_and_export_refuse_implausible_codes(tmp_path, builtin, part, value, message):
    lay = builtin.layout()
    c = lay.default()
    setattr(c, part, np.full(lay.n_id, value) if part == "alpha" else np.array(value))
    lay.save(c, tmp_path / "c.json")
    _one_line_error(run("render", "--code", tmp_path / "c.json", "--integrator", "point",
                        "-o", tmp_path / "x.png"), message)
    assert not (tmp_path / "x.png").exists()
    if part == "alpha":
        _one_line_error(run("model", "export", "builtin", "--code", tmp_path / "c.json", "-o",
                            tmp_path / "x.ply"), message)


def test_outputs_are_not_replaced_without_being_asked(tmp_path):
    out = tmp_path / "x.png"
    out.write_text("mine")
    _one_line_error(run("render", "--integrator", "point", "-o", out), "exists; pass --overwrite")
    assert out.read_text() == "mine"
    assert run("render", "--integrator", "point", "-o", out, "--overwrite").returncode == 0
    _one_line_error(run("model", "export", "builtin", "-o", tmp_path / "x.stl"), ".ply or .obj")
    _one_line_error(run("render", "-o", tmp_path / "x.tif"), ".exr or .png")


def test_unreadable_inputs_are_one_line(tmp_path, fit_inputs):
    from PIL import Image

    (tmp_path / "notes.txt").write_text("text")
    _one_line_error(run("fit", tmp_path / "notes.txt", "--landmarks", fit_inputs / "face.pts",
                        "-o", tmp_path / "o"), "unsupported image type")
    _one_line_error(run("fit", tmp_path, "--landmarks", fit_inputs / "face.pts", "-o",
                        tmp_path / "o"), "is a folder, not an image")
    folder_png = tmp_path / "folder.png"
    folder_png.mkdir()
    _one_line_error(run("fit", folder_png, "--landmarks", fit_inputs / "face.pts", "-o",
                        tmp_path / "o"), "is a folder, not an image")
    Image.open(fit_inputs / "face.png").convert("RGB").save(tmp_path / "face.jpg", quality=95)
    data = (tmp_path / "face.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[:len(data) // 2])
    _one_line_error(run("fit", tmp_path / "cut.jpg", "--landmarks", fit_inputs / "face.pts",
                        "-o", tmp_path / "o"), "truncated")
    pts = json.loads((fit_inputs / "face.json").read_text())["landmarks"]
    (tmp_path / "t.json").write_text(json.dumps(np.asarray(pts).T.tolist()))
    _one_line_error(run("fit", fit_inputs / "face.png", "--landmarks", tmp_path / "t.json",
                        "-o", tmp_path / "o"), f"{tmp_path / 't.json'}: landmarks must be")
    (tmp_path / "text.npz").write_text("not a model")
    _one_line_error(run("model", "info", tmp_path / "text.npz"), "not an mi_face model")


def test_fit_each_fits_many_people_in_one_process(tmp_path, fit_inputs):
    import csv
    import shutil

    photos = tmp_path / "photos"
    photos.mkdir()
    for n in ("anna", "ben"):
        shutil.copy(fit_inputs / "face.png", photos / f"{n}.png")
    (photos / "notes.txt").write_text("not an image")  # folders are read for images only
    r = run("fit", "--each", photos, "--landmarks", fit_inputs / "face.pts",
            fit_inputs / "face.pts", "--stages", "landmarks", "-o", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader((tmp_path / "out" / "summary.csv").open()))
    assert [(row["face"], row["status"]) for row in rows] == [("anna", "fitted"),
                                                             ("ben", "fitted")]
    assert (tmp_path / "out" / "anna" / "anna.ply").is_file()
    assert (tmp_path / "out" / "contact_sheet.png").is_file()
    empty = tmp_path / "empty"
    empty.mkdir()
    _one_line_error(run("fit", "--each", empty, "--landmarks", fit_inputs / "face.pts", "-o",
                        tmp_path / "o2"), "no image files")


def test_fit_each_keeps_hostile_names_inside_the_folder_and_fails_when_nothing_fits(
        tmp_path, fit_inputs):
    """Stems `.` and `..` (files `..png`, `...png`) and two inputs of one stem write inside
    OUT; a batch where every image fails keeps its summary but exits non-zero (issue 45)."""
    import shutil

    photos = tmp_path / "photos"
    photos.mkdir()
    for n in ("..png", "...png", "x.png"):
        shutil.copy(fit_inputs / "face.png", photos / n)
    (tmp_path / "fit.json").write_text("mine")
    r = run("fit", "--each", photos, "--landmarks", *[fit_inputs / "face.pts"] * 3, "--stages",
            "landmarks", "-o", tmp_path / "out")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "fit.json").read_text() == "mine"
    folders = sorted(p.name for p in (tmp_path / "out").iterdir() if p.is_dir())
    assert folders == ["image_0", "image_1", "x"], folders
    far = tmp_path / "far.txt"
    np.savetxt(far, np.full((68, 2), 5000.0))
    r = run("fit", "--each", photos / "x.png", "--landmarks", far, "-o", tmp_path / "bad")
    assert r.returncode == 2 and "no face of the 1 image(s) was fitted" in r.stderr, r.stderr
    assert (tmp_path / "bad" / "summary.csv").is_file()


@pytest.mark.parametrize("extra, message", [
    (["--fov", "0"], "field of view must be in (0, 179)"),
    (["--refine-iterations", "-1", "--stages", "landmarks,refine"], "Refine's iterations"),
])
def test_fit_refuses_values_it_used_to_replace(tmp_path, fit_inputs, extra, message):
    _one_line_error(run("fit", fit_inputs / "face.png", "--landmarks", fit_inputs / "face.pts",
                        *extra, "-o", tmp_path / "o"), message)


def test_a_missing_image_says_so(tmp_path, fit_inputs):
    _one_line_error(run("fit", tmp_path / "nope", "--landmarks", fit_inputs / "face.pts", "-o",
                        tmp_path / "o"), "no such image file")


def test_bench_fit_with_the_environment_behind_the_face(tmp_path):
    r = run("bench", "fit", "--cases", 1, "--size", 64, "--spp", 4, "--sh-only", "--background",
            "environment", "--opt-parts", "albedo,pose,light", "-o", tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)[0]
    assert res["background"] == "environment"
    assert (tmp_path / "fit_builtin_envbg_opt-albedo+pose+light.json").is_file()
    s = res["summary"]["exact"]
    assert s["opt"]["geometric_mm"] == s["landmarks"]["geometric_mm"]  # Opt kept the shape


def test_bench_fit_whole_head_needs_a_model_whose_head_is_known(tmp_path):
    _one_line_error(run("bench", "fit", "--cases", 1, "--size", 64, "--head", "whole", "-o",
                        tmp_path), "ict model only")


def test_bench_fit_with_the_whole_ict_head(tmp_path, ict_npz):
    r = run("bench", "fit", "--model", "ict", "--cases", 1, "--size", 64, "--spp", 4,
            "--iterations", 1, "--samples", 300, "--sh-only", "--head", "whole", "--stages",
            "landmarks", "-o", tmp_path, "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)[0]
    assert res["head"] == "whole" and res["summary"]["exact"]["landmarks"]["geometric_mm"][0] > 0
    assert (tmp_path / "fit_ict_head-whole_iterations-1_samples-300_stages-landmarks"
            ".json").is_file()


@pytest.mark.slow
def test_fit_video_writes_every_export(tmp_path, shared_data):
    """`mi-face fit CLIP` on a real clip's first frames: every file, the animation read back."""
    pytest.importorskip("av")
    pytest.importorskip("mediapipe")
    clip = shared_data / "real" / "videos" / "d19.mp4"
    if not clip.is_file():
        pytest.skip(f"{clip} not present")
    out = tmp_path / "out"
    r = run("fit", clip, "--model", "ict", "--end", "8", "--keyframes", "3", "--stages",
            "landmarks", "-o", out, "--json", env={"MI_FACE_DATA": str(shared_data)})
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout)
    assert summary["frames_fitted"] == 8 and not summary["interrupted"]
    for name in ("codes.npz", "blendshapes.csv", "animation.glb", "identity.ply",
                 "identity.obj", "overlay.mp4", "contact_sheet.png", "clip.json"):
        assert (out / name).is_file(), name
    header = (out / "blendshapes.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["Timecode", "BlendShapeCount", "EyeBlinkLeft"] and len(header) == 63
    pygltflib = pytest.importorskip("pygltflib")
    g = pygltflib.GLTF2().load(str(out / "animation.glb"))
    assert len(g.meshes[0].primitives[0].targets) == 53
    assert g.accessors[g.animations[0].samplers[0].input].count == 8
    # the clip's identity from the committed encoder
    from pathlib import Path

    encoder = Path(__file__).parents[1] / "benchmarks" / "results" / \
        "mofa_ict_encoder_run_xz128k.pt"
    r = run("fit", clip, "--model", "ict", "--end", "4", "--keyframes", "2", "--stages",
            "landmarks", "--no-overlay", "--init", encoder, "-o", tmp_path / "init", "--json",
            env={"MI_FACE_DATA": str(shared_data)})
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout)["frames_fitted"] == 4


def test_fit_video_bad_input_is_one_line(tmp_path):
    pytest.importorskip("av")
    from mi_face.data.video import VideoWriter

    junk = tmp_path / "junk.mp4"
    junk.write_bytes(b"\x00\x00\x00\x18ftypmp42" + bytes(range(256)) * 20)
    r = run("fit", junk, "-o", tmp_path / "o1")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "junk.mp4" in r.stderr
    assert not (tmp_path / "o1").exists()
    blank = tmp_path / "blank.mp4"
    with VideoWriter(blank, 10, (128, 128)) as v:
        for _ in range(5):
            v.write(np.full((128, 128, 3), 0.3, np.float32))
    r = run("fit", blank, "-o", tmp_path / "o2", "--detector", "dlib-hog")
    assert r.returncode == 2 and "no face found in 5 frame" in r.stderr, r.stderr[-500:]
    assert "Traceback" not in r.stderr and not (tmp_path / "o2").exists()
    r = run("fit", blank, "-o", tmp_path / "o3", "--stride", "0")
    assert r.returncode == 2 and "stride" in r.stderr


def test_corpus_of_photos_and_bad_sources(tmp_path, fit_inputs):
    pytest.importorskip("dlib")
    src = tmp_path / "src"
    src.mkdir()
    shutil.copy(fit_inputs / "face.png", src / "face.png")
    shutil.copy(fit_inputs / "face.pts", src / "face.pts")
    r = run("corpus", "--photos", src, "--size", 64, "-o", tmp_path / "c")
    assert r.returncode == 0 and "corpus of 1 real faces" in r.stdout, r.stdout + r.stderr
    assert json.loads((tmp_path / "c" / "manifest.json").read_text())["renderer"] == "photos"
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "a.jpg").write_bytes(b"junk")
    (junk / "b.mp4").write_bytes(b"junk" * 100)
    r = run("corpus", "--photos", junk, "-o", tmp_path / "j")
    assert r.returncode == 2 and "no usable face in 2 source" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr


def test_sigterm_cleans_up_like_ctrl_c(tmp_path, fit_inputs):
    """A batch system's SIGTERM stops `fit --each` as Ctrl-C does: exit 130, no hidden
    temporary folder or lock left beside the output."""
    import signal
    import time

    src = tmp_path / "in"
    src.mkdir()
    for k in range(30):
        shutil.copy(fit_inputs / "face.png", src / f"f{k:02d}.png")
    p = subprocess.Popen([sys.executable, "-m", "mi_face.cli", "fit", "--each", str(src),
                          "--detector", "dlib-hog", "-o", str(tmp_path / "out")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while time.time() < deadline and not any(tmp_path.glob(".out.tmp-*")):
        time.sleep(0.2)  # until the run has started writing
    time.sleep(1.0)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130 and "interrupted" in err, err[-1000:]
    assert not list(tmp_path.glob(".out*")) and not (tmp_path / "out").exists()
