"""The video fit: the temporal prior, the identity held, one identity over frames, the clip
end to end with a scripted detector, and its files read back."""

import copy
import dataclasses

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.detect import Face
from mi_face.errors import ConfigError
from mi_face.fitting.landmark_init import TemporalPrior, fit_landmarks
from mi_face.fitting.video import VideoSettings, fit_clip, fit_identity, write_clip_outputs
from mi_face.metrics import geometric_error

CAM = Camera.from_fov(160, 160, 25)


def frames_of_one_person(model, n, seed=0):
    """n codes of one person: a fixed identity, pose and expression moving smoothly, and
    their exact 68 landmarks."""
    rng = np.random.default_rng(seed)
    lay = model.layout()
    alpha = 0.8 * rng.standard_normal(model.n_id)
    codes, pts = [], []
    for k in range(n):
        c = lay.default()
        c.alpha = alpha
        c.delta = 0.3 + 0.3 * np.sin(0.4 * k + np.arange(model.n_exp))  # blendshapes: [0, 1]
        c.rotation = np.radians([3 * np.sin(0.3 * k), 10 * np.sin(0.2 * k), 0.0])
        c.translation = np.array([0.0, 0.0, 520.0])
        V = model.shape(c.alpha, c.delta)
        codes.append(c)
        pts.append(CAM.project_posed(V[model.landmarks], c.rotation, c.translation))
    return alpha, codes, pts


def test_temporal_prior_rows_and_jacobian(small):
    lay = small.layout()
    prev = lay.default()
    prev.delta = np.linspace(-1, 1, small.n_exp)
    prev.rotation, prev.translation = np.array([0.1, -0.2, 0.05]), np.array([3.0, -2.0, 500.0])
    nxt = copy.deepcopy(prev)
    nxt.delta = nxt.delta[::-1]
    prior = TemporalPrior((prev, nxt), 0.25, np.radians(2.0), 5.0)
    k_id = 2
    p = np.random.default_rng(1).standard_normal(6 + k_id + small.n_exp)
    J = prior.jacobian(len(p), k_id)
    h = 1e-6
    fd = np.stack([(prior.rows(p + h * e, k_id) - prior.rows(p - h * e, k_id)) / (2 * h)
                   for e in np.eye(len(p))], 1)
    np.testing.assert_allclose(J, fd, atol=1e-6)
    q = np.concatenate([prev.rotation, prev.translation, np.zeros(k_id), prev.delta])
    assert np.allclose(prior.rows(q, k_id)[:6 + small.n_exp], 0)


def test_identity_held_and_temporal_prior_in_the_landmark_fit(small):
    alpha, codes, pts = frames_of_one_person(small, 2)
    conf = (small.landmarks >= 0).astype(float)
    f = fit_landmarks(small, CAM, pts[1], conf, identity=alpha)
    np.testing.assert_allclose(f.code.alpha, alpha)  # held
    assert f.rms_px < 0.3
    # a prior towards the previous frame, strong, pulls the expression towards it
    prev = copy.deepcopy(codes[0])
    free = fit_landmarks(small, CAM, pts[1], conf, code=copy.deepcopy(prev), warm=True,
                         identity=alpha)
    tied = fit_landmarks(small, CAM, pts[1], conf, code=copy.deepcopy(prev), warm=True,
                         identity=alpha, temporal=TemporalPrior((prev,), 1e-3, 1e-4, 1e-2))
    assert np.abs(tied.code.delta - prev.delta).max() < 0.05 * \
        np.abs(free.code.delta - prev.delta).max()


def test_one_identity_over_frames(small):
    alpha, codes, pts = frames_of_one_person(small, 6, seed=2)
    rng = np.random.default_rng(3)
    conf = (small.landmarks >= 0).astype(float)
    from mi_face.fitting.problem import Observation

    obs = [Observation(np.zeros((1, 1, 3)), p + rng.normal(0, 1.0, p.shape), conf)
           for p in pts]
    truth = small.shape(alpha)
    errors = []
    for rounds in (0, 2):
        found, per_frame = fit_identity(small, CAM, obs, rounds=rounds)
        assert len(per_frame) == len(obs)
        assert all(np.array_equal(c.alpha, found) for c in per_frame)
        errors.append(geometric_error(small, small.shape(found), truth))
    assert errors[0] < 0.8 * geometric_error(small, small.mean_shape.astype(float), truth)
    # where the model is exact, the joint energy (one prior for all frames) gets closer
    assert errors[1] < errors[0]


class ScriptedDetector:
    """Faces of a synthetic clip: frame k's exact landmarks; the frame number is read from the
    image's brightness (frame k is filled with FRAME_LEVEL(k))."""

    dense = False
    name = "scripted"

    def __init__(self, pts, blank=()):
        self.pts, self.blank = pts, set(blank)

    def _face(self, image):
        k = int(round((float(image[0, 0, 1]) - 0.05) / 0.02))
        if k in self.blank:
            return None
        p = self.pts[k]
        c, r = p.mean(0), 1.2 * np.abs(p - p.mean(0)).max()
        return Face(box=(c[0] - r, c[1] - r, c[0] + r, c[1] + r), score=1.0, landmarks=p,
                    confidence=np.ones(68))

    def detect(self, image):
        f = self._face(image)
        return [] if f is None else [f]

    def landmarks_in(self, image, box, score=1.0):
        return self._face(image)


@pytest.fixture(scope="module")
def clip_folder(tmp_path_factory, small):
    from mi_face.data.images import write_png

    folder = tmp_path_factory.mktemp("frames")
    alpha, codes, pts = frames_of_one_person(small, 8, seed=4)
    for k in range(8):
        write_png(folder / f"{k:04d}.png", np.full((160, 160, 3), 0.05 + 0.02 * k, np.float32))
    return folder, alpha, codes, pts


def test_clip_end_to_end_and_its_files(tmp_path, small, clip_folder):
    from mi_face.data.video import open_clip
    from mi_face.fitting import FitSettings

    folder, alpha, codes, pts = clip_folder
    clip = open_clip(folder)
    det = ScriptedDetector(pts, blank={5})
    video = VideoSettings(max_size=None, keyframes=4)
    settings = FitSettings(stages=("landmarks",))
    fit = fit_clip(clip, small, det, video, settings, fov_y_deg=25, progress=lambda m: None)
    assert fit.frames == [0, 1, 2, 3, 4, 6, 7] and fit.missing == {5: "no face"}
    assert max(fit.landmark_rms_px) < 0.5
    truth = small.shape(alpha)
    assert geometric_error(small, small.shape(fit.animation.alpha), truth) < \
        0.5 * geometric_error(small, small.mean_shape.astype(float), truth)
    np.testing.assert_allclose(fit.animation.rotation[:, 1],
                               [codes[k].rotation[1] for k in fit.frames], atol=0.02)
    out = tmp_path / "out"
    out.mkdir()
    summary = write_clip_outputs(out, small, clip, fit, video, settings, lambda m: None)
    for name in summary["files"] + ["clip.json"]:
        assert (out / name).is_file() and (out / name).stat().st_size > 0, name
    assert summary["frames_fitted"] == 7 and summary["missing"] == {"5": "no face"}
    saved = np.load(out / "codes.npz")
    np.testing.assert_array_equal(saved["frames"], fit.frames)
    np.testing.assert_allclose(saved["x"], fit.x)
    # the overlay video has every frame up to the last fitted one
    assert len(list(open_clip(out / "overlay.mp4").frames())) == 8


def test_clip_without_a_face_and_bad_settings(small, clip_folder):
    from mi_face.data.video import open_clip
    from mi_face.errors import LandmarkError

    folder, _, _, pts = clip_folder
    with pytest.raises(LandmarkError, match="no face found in 8 frame"):
        fit_clip(open_clip(folder), small, ScriptedDetector(pts, blank=range(8)),
                 VideoSettings(max_size=None), progress=lambda m: None)
    for bad in ({"stride": 0}, {"start": 4, "end": 2}, {"keyframes": 0}, {"delta_step": 0},
                {"max_size": 10}, {"face": -1}):
        with pytest.raises(ConfigError):
            dataclasses.replace(VideoSettings(), **bad)


def test_kept_images_stay_bounded(small, clip_folder):
    """Tracking keeps the images of at most KEPT_PER_KEYFRAME frames per keyframe (+1),
    spread evenly, however long the clip."""
    from mi_face.data.video import open_clip
    from mi_face.fitting.video import KEPT_PER_KEYFRAME, _camera, _has_image, _track

    folder, _, _, pts = clip_folder
    settings = VideoSettings(max_size=None, keyframes=1)
    tracked, missing, stopped = _track(open_clip(folder), small, ScriptedDetector(pts),
                                       settings, _camera((160, 160), 25), lambda m: None,
                                       False)
    assert len(tracked) == 8 and not missing and not stopped
    kept = [k for k, t in enumerate(tracked) if _has_image(t)]
    assert len(kept) <= KEPT_PER_KEYFRAME + 1 and kept[0] == 0
    assert len(set(np.diff(kept))) == 1  # evenly spread


def test_clip_identity_from_an_encoder(small, clip_folder):
    """With `init` (an encoder's codes) the encoder's mean identity over the kept frames is
    the prior mean of the keyframes' landmark fits: a prediction at the truth keeps the fits
    there, one far off is pulled back by the landmarks; pose and expression come from each
    frame's landmarks."""
    from mi_face.data.video import open_clip
    from mi_face.fitting import FitSettings

    folder, alpha, codes, pts = clip_folder
    lay = small.layout()
    seen = []

    def encoder_at(offset):
        def encoder(observations, camera):
            seen.append(len(observations))
            out = []
            for k, _ in enumerate(observations):
                c = copy.deepcopy(codes[0])
                c.alpha = alpha + offset + (0.1 if k % 2 else -0.1)  # noise around it
                out.append(lay.join(c))
            return np.stack(out)
        return encoder

    truth = small.shape(alpha)
    errors = {}
    for offset in (0.0, 1.5):
        fit = fit_clip(open_clip(folder), small, ScriptedDetector(pts),
                       VideoSettings(max_size=None, keyframes=4),
                       FitSettings(stages=("landmarks",)), fov_y_deg=25,
                       progress=lambda m: None, init=encoder_at(offset))
        assert max(fit.landmark_rms_px) < 0.5
        errors[offset] = geometric_error(small, small.shape(fit.animation.alpha), truth)
    assert seen == [8, 8]  # once per clip, over every kept frame
    prior_error = geometric_error(small, small.shape(alpha + 1.5), truth)
    assert errors[0.0] < 0.2 and errors[1.5] < 0.5 * prior_error


def test_identity_prior_moves_the_landmark_fit(small):
    alpha, codes, pts = frames_of_one_person(small, 1, seed=6)
    conf = (small.landmarks >= 0).astype(float)
    noisy = pts[0] + np.random.default_rng(0).normal(0, 3.0, pts[0].shape)
    truth = small.shape(alpha)
    plain = fit_landmarks(small, CAM, noisy, conf)
    primed = fit_landmarks(small, CAM, noisy, conf, identity_prior=alpha)
    assert geometric_error(small, small.shape(primed.code.alpha), truth) < \
        geometric_error(small, small.shape(plain.code.alpha), truth)
