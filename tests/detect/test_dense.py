"""Dense landmarks: the correspondence's measurement and data file (no detector needed), the
landmark stage and Opt with dense points, and the MediaPipe backend on small photos (skipped
without `pip install mi_face[dense]`)."""

import dataclasses
import json
import os
import subprocess
import sys
from importlib.util import find_spec

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.detect.correspondence import DenseCorrespondence, load_correspondence, topology_key
from mi_face.errors import ConfigError

from .conftest import nme_to_annotation

needs_mediapipe = pytest.mark.skipif(find_spec("mediapipe") is None, reason="the dense detector "
                                     "extra is not installed (pip install mi_face[dense])")


def run(*args):
    return subprocess.run([sys.executable, "-m", "mi_face.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=600, env=dict(os.environ))


def test_surface_hits_find_the_projected_surface_points(small):
    """A ray through the projection of a point inside a front-facing triangle hits that
    triangle at that point's barycentrics."""
    from mi_face.detect.measure import surface_hits
    from mi_face.geometry import vertex_normals

    cam = Camera.from_fov(200, 200, 25)
    code = small.layout().default()
    code.translation = np.array([0.0, 0.0, 600.0])
    V = small.mean_shape.astype(np.float64)
    F = small.triangles
    n = vertex_normals(V, F)
    front = np.flatnonzero(n[F].mean(1)[:, 2] > 0.9)[::40][:20]  # facing the camera
    bary = np.array([0.2, 0.3, 0.5])
    P = np.einsum("k,tkd->td", bary, V[F[front]])
    tri, b = surface_hits(small, cam, code, V, cam.project_posed(P, code.rotation,
                                                                 code.translation))
    hit = tri == front
    assert hit.mean() > 0.8  # a few may lie behind a nearer surface
    np.testing.assert_allclose(b[hit], np.broadcast_to(bary, b[hit].shape), atol=2e-3)
    far = surface_hits(small, cam, code, V, np.array([[1.0, 1.0]]))[0]
    assert far[0] == -1


def test_placements_keep_consistent_points_only():
    """A point placed within 1 mm over the views is kept at the corner nearest its mean; one
    that scatters by 20 mm, or that the rays miss in half the views, is not."""
    from mi_face.detect.measure import _placements

    rng = np.random.default_rng(0)
    mean = np.array([[0.0, 0, 0], [10, 0, 0], [0, 10, 0], [50, 50, 0]])
    K = 12
    placed = np.zeros((K, 3, 3))
    placed[:, 0] = [1.0, 1.0, 0] + rng.normal(0, 0.5, (K, 3))
    placed[:, 1] = rng.normal(0, 20, (K, 3))
    placed[:, 2] = [9.0, 1.0, 0]
    placed[: K // 2, 2] = np.nan
    corners = np.broadcast_to(np.array([0, 1, 2]), (K, 3, 3)).copy()
    vertices, spread = _placements(placed, corners, mean)
    assert vertices.tolist() == [0, -1, -1]
    assert 0.3 < spread[0] < 1.5


def test_correspondence_file_round_trip_and_weights():
    c = DenseCorrespondence("d", "abc", np.array([3, -1, 7]), np.array([1.0, np.nan, 2.0]),
                            np.array([0.01, np.nan, 0.03]), 5, noise_scale=3.0)
    back = DenseCorrespondence.from_json(c.to_json())
    assert back.vertices.tolist() == [3, -1, 7] and np.isnan(back.spread_mm[1])
    assert back.sigma_share == pytest.approx(0.06) and back.noise_scale == 3.0
    np.testing.assert_allclose(back.weights(), [1.0, 0.0, (0.02 / 0.03) ** 2])


def test_noise_calibration_trusts_exact_points_most(small):
    """Views whose dense points are the exact projections of the correspondence's vertices:
    the least assumed noise fits the true shapes best."""
    from mi_face.detect.measure import View
    from mi_face.fitting.dense import NOISE_SCALES, calibrate_noise

    _, _, _, dense = dense_case(small, 80)
    corr = DenseCorrespondence("d", "t", dense.vertices, np.ones(80), np.full(80, 0.01), 3)
    views = []
    for seed in range(1, 4):
        cam, code, V, _ = dense_case(small, 80, seed=seed)
        uv = cam.project_posed(V[dense.vertices], code.rotation, code.translation)
        views.append(View(uv, 120.0, code, V, cam))
    best, errors = calibrate_noise(small, corr, views, progress=lambda m: None)
    assert best == NOISE_SCALES[0] and set(errors) == set(NOISE_SCALES)


def test_packaged_correspondences_and_a_missing_one(builtin, ict_face):
    for model in (builtin, ict_face):
        c = load_correspondence(model, "mediapipe")
        assert c.topology == topology_key(model) and c.vertices.shape == (478,)
        assert 150 < c.used.sum() < 478 and c.vertices.max() < model.n_vertices
        w = c.weights()
        assert np.all((w >= 0) & (w <= 1)) and np.all(w[~c.used] == 0)
        assert 0.005 < c.sigma_share < 0.2 and c.noise_scale >= 1.0
    other = dataclasses.replace(builtin, triangles=builtin.triangles[:-10])
    with pytest.raises(ConfigError, match="mi-face model correspondence"):
        load_correspondence(other, "mediapipe")


def dense_case(model, n_points=200, noise=0.0, seed=0):
    """A posed face and exact (or noisy) projections of `n_points` of its vertices that face
    the camera."""
    from mi_face.camera import pose_to_camera
    from mi_face.fitting.problem import DensePoints

    rng = np.random.default_rng(seed)
    cam = Camera.from_fov(240, 240, 25)
    code = model.layout().default()
    code.alpha, code.delta, _ = model.sample(rng, 0.8, 0.3)
    code.rotation = np.radians([5.0, 20.0, 0.0])
    code.translation = np.array([0.0, 0.0, 600.0])
    V = model.shape(code.alpha, code.delta)
    R, t = pose_to_camera(code.rotation, code.translation)
    P = V @ R.T + t
    facing = np.einsum("ij,ij->i", model.vertex_normals(V) @ R.T,
                       -P / np.linalg.norm(P, axis=1, keepdims=True))
    front = np.flatnonzero(model.regions["face"] & (facing > 0.6))
    vertices = rng.choice(front, n_points, replace=False)
    uv = cam.project_posed(V[vertices], code.rotation, code.translation)
    uv = uv + rng.normal(0, noise, uv.shape)
    return cam, code, V, DensePoints(uv, vertices, np.ones(n_points), max(noise, 1.0))


def test_landmark_stage_with_dense_points_alone_recovers_the_shape(builtin):
    """No usable iBUG point (confidence 0) and 200 exact dense points: pose and shape are
    recovered far better than the mean face; an outlier among them is left out."""
    from mi_face.fitting.landmark_init import fit_landmarks_robust
    from mi_face.metrics import geometric_error

    cam, code, V, dense = dense_case(builtin)
    uv = dense.uv.copy()
    uv[3] += 60.0
    dense = dataclasses.replace(dense, uv=uv)
    f = fit_landmarks_robust(builtin, cam, np.zeros((68, 2)), np.zeros(68), 1.0, dense=dense)
    assert f.vertices.shape == (68 + 200,) and f.dropped[68 + 3] and f.dropped.sum() <= 10
    Vf = builtin.shape(f.code.alpha, f.code.delta)
    mean = builtin.mean_shape.astype(np.float64)
    assert geometric_error(builtin, Vf, V) < 0.6 * geometric_error(builtin, mean, V)
    np.testing.assert_allclose(f.code.rotation, code.rotation, atol=0.04)  # size vs depth


def test_dense_error_against_the_projected_correspondence(builtin):
    cam, code, V, dense = dense_case(builtin, 30)
    vertices = np.full(40, -1)
    vertices[:30] = dense.vertices
    corr = DenseCorrespondence("d", "t", vertices, np.ones(40), np.full(40, 0.01), 3)
    points = np.concatenate([dense.uv, np.full((10, 2), 1e4)])  # unused points far off
    assert corr.error_px(points, cam, V, code) == pytest.approx(0.0, abs=1e-9)
    assert corr.error_px(points + [3.0, 4.0], cam, V, code) == pytest.approx(5.0)


def test_dense_confidence_is_the_inverse_variance_ratio():
    from mi_face.fitting.problem import DensePoints

    d = DensePoints(np.zeros((3, 2)), np.array([1, -1, 2]), np.array([1.0, 1.0, 0.5]), 4.0)
    np.testing.assert_allclose(d.confidence_at(2.0), [0.25, 0.0, 0.125])


def test_opt_lanes_carry_the_dense_points(builtin):
    from mi_face.fitting.problem import (
        OPT_WEIGHTS,
        Observation,
        landmark_frame_px,
        landmark_lanes_args,
    )

    cam, code, V, dense = dense_case(builtin, 10)
    obs = Observation(np.zeros((240, 240, 3), np.float32), np.zeros((68, 2)), np.ones(68),
                      dense=dense)
    x = builtin.layout().join(code)
    vertices, uv, conf = landmark_lanes_args(builtin, obs, OPT_WEIGHTS, cam, x)
    assert vertices.shape == (78,) and uv.shape == (1, 78, 2) and conf.shape == (1, 78)
    np.testing.assert_array_equal(vertices[68:], dense.vertices)
    # the dense points weigh by their noise, in the face's frame as the 68 do
    frame = (cam.width / landmark_frame_px(builtin, cam, x, builtin.landmarks)) ** 2
    np.testing.assert_allclose(conf[0, 68:], frame * dense.confidence_at(2.0), rtol=1e-6)


def test_fit_with_dense_points_runs_both_stages(builtin):
    from mi_face.fitting import Fitter, Observation
    from mi_face.fitting.pipeline import FitSettings
    from mi_face.integrators.render import render_image

    cam, code, V, dense = dense_case(builtin, 150, noise=1.0)
    image = render_image(builtin, code, cam, "raster")
    r = Fitter(builtin, cam).fit([Observation(image, np.zeros((68, 2)), np.zeros(68),
                                              dense=dense)],
                                 FitSettings().with_opt(iterations=1, pose_iterations=1),
                                 progress=lambda m: None)
    assert np.isfinite(r.x).all() and set(r.snapshots) == {"landmarks", "opt"}


@needs_mediapipe
def test_mediapipe_on_small_photos(shared_data, takeo):
    """takeo.ppm: one face, 478 points around it, its 68 within 5 % of the annotation (NME);
    Einstein at his lectern (a 90 px face in an 817 px greyscale photo) is found too."""
    from mi_face.data.images import read_image
    from mi_face.detect import detector

    det = detector("mediapipe")
    faces = det.detect(read_image(takeo))
    assert len(faces) == 1 and faces[0].dense.shape == (478, 2)
    nme = nme_to_annotation(faces[0].landmarks, takeo)
    assert nme < 0.05, nme
    assert 0 < faces[0].score <= 1
    einstein = read_image(shared_data / "photos" / "einstein.jpg")
    assert len(det.detect(einstein)) >= 1
    assert det.detect(np.full((120, 160, 3), 0.3, np.float32)) == []


@needs_mediapipe
def test_cli_fit_with_mediapipe_and_a_correspondence(tmp_path, takeo):
    r = run("fit", takeo, "--detector", "mediapipe", "--iterations", 1, "--landmark-noise", 4,
            "-o", tmp_path / "f", "--json")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "f" / "takeo.face0.ply").is_file()
    # the 68 points' noise does not reach the dense points, and the fit says so (issue 44)
    assert "--landmark-noise sets the noise of 68 landmark points" in r.stderr
    r = run("detect", takeo, "--detector", "mediapipe", "-o", tmp_path / "d", "--json")
    assert r.returncode == 0, r.stderr
    face = json.loads((tmp_path / "d" / "takeo.face0.json").read_text())
    assert len(face["dense"]) == 478


@needs_mediapipe
def test_cli_model_correspondence(tmp_path):
    out = tmp_path / "c.json"
    r = run("model", "correspondence", "builtin", "--views", 3, "--size", 320, "--spp", 32,
            "-o", out, "--json")
    assert r.returncode == 0, r.stderr
    rep = json.loads(r.stdout)
    c = DenseCorrespondence.from_json(out.read_text())
    assert rep["kept"] == int(c.used.sum()) > 50 and c.views == 3
    assert rep["noise_scale"] == c.noise_scale >= 1.0
    r = run("model", "correspondence", "builtin", "--views", 3, "-o", out)
    assert r.returncode == 2 and "--overwrite" in r.stderr
    r = run("model", "correspondence", "builtin", "--detector", "dlib", "-o", tmp_path / "x")
    assert r.returncode == 2 and "no dense points" in r.stderr


def test_a_mediapipe_that_breaks_at_import_is_one_clear_error(monkeypatch):
    """A broken install (any exception at import, not only ImportError) is DetectorMissing
    with the reason and the install hint, not a traceback (issue 45)."""
    import builtins

    from mi_face.detect import DetectorMissing
    from mi_face.detect.mediapipe_backend import MediaPipeDetector

    real_import = builtins.__import__

    def broken(name, *args, **kwargs):
        if name == "mediapipe":
            raise RuntimeError("protobuf mismatch\nmore")
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", broken)
    with pytest.raises(DetectorMissing, match=r"does not load \(RuntimeError: protobuf mismatch\)"):
        MediaPipeDetector()
