"""A clip of one person fitted as one face: one identity, per-frame expression and pose.

    fit = fit_clip(open_clip("talk.mp4"), model, detector, VideoSettings(), FitSettings())
    fit.animation          # model.animation.Animation: times, alpha, per-frame delta and pose
    write_clip_outputs(out, model, clip, fit, settings)

Fitting each frame alone gives each frame its own identity (the same person's changed by
1.4-1.6 mm between frames of the shared clips) and a shape that shakes from frame to frame.
Here the clip is fitted in three steps:

1. Track (`detect.track.FaceTracker`): the face found in the first frame and followed; frames
   without it are reported and left out. `VideoSettings.keyframes` frames spread over the
   clip keep their images.
2. Identity over the keyframes: each keyframe's landmark fit alone, and the mean of their
   identities (what the landmark stage does with several photos of one person). With
   `identity_rounds` > 0, that many rounds follow of (per keyframe, pose and expression with
   the identity held) and (the identity alone, from all keyframes' landmarks at once under
   one prior): the MAP of the summed energy, FML's idea of one identity across frames
   (thesis ch. 6). Where the model is exact it lands nearer the truth
   (tests/fitting/test_video.py); on the real clips it made the identities of a clip's two
   halves differ 2.4-4.4 times more (and the people 3.4 times more: docs/video.md), so the
   default is the mean, one small identity that stays the same over a clip. With "opt" in
   the stages, Opt then fits the keyframes as the several images of one person
   (`pipeline.Fitter`: identity and albedo shared when its parts include them), the clip
   takes its identity and albedo, and each frame the light of its nearest keyframe.
3. Per frame, pose and expression from its landmarks with the identity held, started from
   the previous frame's and tied to it by a random-walk prior (`landmark_init.TemporalPrior`),
   then `smoothing_sweeps` sweeps that tie each frame to both neighbours: a frame costs a few
   small solves, and the face does not shake where the landmarks do.

Ctrl-C in steps 1 or 3 keeps the frames finished so far.
"""

from __future__ import annotations

import copy
import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera
from ..errors import ConfigError, LandmarkError, MiFaceError
from .landmark_init import TemporalPrior, fit_landmarks_robust, projection_jacobian
from .problem import Observation


@dataclass(frozen=True)
class VideoSettings:
    """What `fit_clip` does beyond the stages' own settings."""

    start: int = 0  # the first frame fitted (frame numbers from 0)
    end: int | None = None  # the frame after the last (None: the clip's end)
    stride: int = 1  # every stride-th frame
    max_size: int | None = 512  # frames fitted with their longer side reduced to this (px)
    face: int = 0  # the face followed: K-th largest in the first frame with faces
    # frames whose landmarks (and images, for Opt) fit the identity; more average more
    # detector noise away, each costs a cold landmark fit (about 0.3 s with ICT)
    keyframes: int = 16
    identity_rounds: int = 0  # rounds of the summed-energy identity (step 2); 0: the mean
    # the temporal prior's steps: the frame-to-frame change counted as one standard deviation
    # (a talking head at 25-30 frames/s turns by about a degree a frame and moves its mouth
    # through a blendshape's range in 4-8 frames)
    delta_step: float = 0.25
    rotation_step_deg: float = 2.0
    translation_step_mm: float = 5.0
    # sweeps after the forward pass that tie each frame to the frame after it as well
    smoothing_sweeps: int = 1

    def __post_init__(self):
        from ..data.video import check_range

        check_range(self.start, self.end, self.stride)
        if self.max_size is not None and self.max_size < 64:
            raise ConfigError(f"the frame size must be at least 64 px, got {self.max_size}")
        if self.face < 0 or self.keyframes < 1 or min(self.identity_rounds,
                                                        self.smoothing_sweeps) < 0:
            raise ConfigError("--face must be >= 0, --keyframes >= 1, the identity rounds and "
                              "smoothing sweeps >= 0")
        if not all(np.isfinite(v) and v > 0 for v in (
                self.delta_step, self.rotation_step_deg, self.translation_step_mm)):
            raise ConfigError("the temporal prior's steps must be positive numbers")


@dataclass
class ClipFit:
    """The fit of a clip: `animation` over the fitted frames (`frames` their numbers),
    `x` (F, size) their full codes, per frame `landmark_rms_px`, the frames without the face
    (`missing`: number -> why), the camera, the identity's `keyframes`, `albedo` (N, 3),
    per-step seconds, and whether Ctrl-C stopped it."""

    animation: object
    frames: list
    x: np.ndarray
    landmark_rms_px: list
    missing: dict
    camera: Camera
    keyframes: list
    albedo: np.ndarray
    seconds: dict = field(default_factory=dict)
    interrupted: bool = False


@dataclass
class _Tracked:
    index: int
    time: float
    obs: Observation  # image kept for keyframes only (else a 1x1 placeholder)


def _camera(size: tuple[int, int], fov_y_deg: float | None) -> Camera:
    from .inputs import DEFAULT_FOV_DEG

    return Camera.from_fov(size[0], size[1], DEFAULT_FOV_DEG if fov_y_deg is None
                           else fov_y_deg)


def fit_clip(clip, model, detector, settings: VideoSettings = VideoSettings(),
             fit_settings=None, fov_y_deg: float | None = None, progress=print,
             show_bar: bool = False, init=None) -> ClipFit:
    """Fit the clip's face (see the module docstring); a clip in which the face is never
    found is a LandmarkError. `init(observations, camera)`: an encoder's codes
    (`mi-face fit CLIP --init`); the clip's identity is then `encoder_identity`'s, the
    encoder's mean identity as the keyframes' landmark prior."""
    from ..data.video import scaled_size
    from .pipeline import FitSettings

    fit_settings = fit_settings or FitSettings()
    size = scaled_size(clip.size, settings.max_size)
    camera = _camera(size, fov_y_deg)
    seconds: dict = {}
    t0 = time.perf_counter()
    tracked, missing, interrupted = _track(clip, model, detector, settings, camera, progress,
                                           show_bar)
    seconds["track"] = time.perf_counter() - t0
    if not tracked:
        raise LandmarkError(f"{clip.path}: no face found in {len(missing)} frame(s)"
                            + (f" ({clip.problems[0]})" if clip.problems else ""))
    t0 = time.perf_counter()
    pool = [k for k, t in enumerate(tracked) if _has_image(t)]
    keys = [pool[i] for i in _keyframe_picks(len(pool), settings.keyframes)]
    key_obs = [tracked[k].obs for k in keys]
    if init is None:
        alpha, key_codes = fit_identity(model, camera, key_obs, fit_settings.sigma_px,
                                        settings.identity_rounds)
    else:
        alpha, key_codes = encoder_identity(model, camera, key_obs,
                                            [tracked[k].obs for k in pool], init,
                                            fit_settings.sigma_px)
    seconds["identity"] = time.perf_counter() - t0
    lay = model.layout()
    albedo, key_x = model.albedo(None), None
    if any(s in fit_settings.stages for s in ("opt", "path", "refine")):
        t0 = time.perf_counter()
        alpha, albedo, key_x = _photometric_keyframes(model, camera, tracked, keys, key_codes,
                                                      alpha, fit_settings, progress)
        seconds["photometric"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    frames, X, rms, more_missing, stopped = _per_frame(model, camera, tracked, alpha,
                                                       settings, fit_settings, show_bar)
    seconds["frames"] = time.perf_counter() - t0
    missing.update(more_missing)
    if not frames:
        raise LandmarkError(f"{clip.path}: no frame's landmarks could be fitted")
    if key_x is not None:  # each frame takes the light (and albedo) of its nearest keyframe
        key_frames = np.array([tracked[k].index for k in keys])
        for i, f in enumerate(frames):
            near = key_x[int(np.argmin(np.abs(key_frames - f)))]
            c, n = lay.split(X[i]), lay.split(near)
            X[i] = lay.join(dataclasses.replace(c, beta=n.beta, gamma=n.gamma))
    from ..model.animation import Animation

    codes = [lay.split(x) for x in X]
    times = {t.index: t.time for t in tracked}
    animation = Animation(times=np.array([times[f] for f in frames]), alpha=alpha,
                          delta=np.stack([c.delta for c in codes]),
                          rotation=np.stack([c.rotation for c in codes]),
                          translation=np.stack([c.translation for c in codes]),
                          fps=clip.fps / settings.stride)
    return ClipFit(animation, frames, X, rms, dict(sorted(missing.items())), camera,
                   [tracked[k].index for k in keys], albedo, seconds,
                   interrupted or stopped)


def _keyframe_picks(n: int, count: int) -> list[int]:
    """`count` positions spread evenly over n tracked frames (all of them when fewer)."""
    return sorted(set(np.linspace(0, n - 1, min(n, count)).round().astype(int).tolist()))


def _track(clip, model, detector, settings: VideoSettings, camera: Camera, progress,
           show_bar: bool):
    """Step 1: per frame with the face its observation (landmarks; the image only for the
    frames that can become keyframes), and frame -> why for the others."""
    from tqdm import tqdm

    from ..detect.track import FaceTracker
    from .inputs import MIN_FACE_PX, detected_observation, detector_correspondence

    correspondence = detector_correspondence(model, detector)
    tracker = FaceTracker(detector, settings.face)
    tracked, missing = [], {}
    total = None
    if clip.count:
        end = clip.count if settings.end is None else min(settings.end, clip.count)
        total = max(0, -(-(end - settings.start) // settings.stride))
    bar = tqdm(total=total, unit="frame", desc="tracking", disable=not show_bar, leave=False)
    # The images of every `every`-th tracked frame are kept, at most KEPT_PER_KEYFRAME per
    # keyframe: when more are kept, every other one is dropped and `every` doubles, so memory
    # stays bounded for a clip of any length (and of unknown length).
    every, kept = 1, 0
    interrupted = False
    try:
        for frame in clip.frames(settings.start, settings.end, settings.stride,
                                 settings.max_size):
            bar.update()
            face, _ = tracker(frame.image)
            if face is None:
                missing[frame.index] = "no face"
                continue
            if face.size < MIN_FACE_PX:
                missing[frame.index] = f"face {face.size:.0f} px, smaller than {MIN_FACE_PX}"
                continue
            keep = len(tracked) % every == 0
            obs = detected_observation(Observation(frame.image if keep else _NO_IMAGE), face,
                                       correspondence)
            tracked.append(_Tracked(frame.index, frame.time, obs))
            kept += keep
            if kept > KEPT_PER_KEYFRAME * settings.keyframes:
                every *= 2
                for k in range(0, len(tracked), every // 2):
                    if k % every:
                        tracked[k].obs = dataclasses.replace(tracked[k].obs, image=_NO_IMAGE)
                kept = -(-len(tracked) // every)
    except KeyboardInterrupt:
        interrupted = True
        progress(f"interrupted: fitting the {len(tracked)} frame(s) tracked so far")
    finally:
        bar.close()
    for p in clip.problems:
        progress(f"note: {p}")
    return tracked, missing, interrupted


KEPT_PER_KEYFRAME = 4
_NO_IMAGE = np.zeros((1, 1, 3), np.float32)


def _has_image(t: _Tracked) -> bool:
    return t.obs.image.shape[0] > 1


def _landmark_rows(model, obs: Observation, fit, sigma_px: float):
    """The used points of a landmark fit: their vertices, detections (px) and weights
    sqrt(c) / sigma_px, as `landmark_init.fit_landmarks` weighs them."""
    pts, conf = obs.landmarks, np.where(fit.dropped[:len(obs.landmarks)], 0.0, obs.confidence)
    if obs.dense is not None:
        pts = np.concatenate([pts, obs.dense.uv])
        conf = np.concatenate([conf, np.where(fit.dropped[len(obs.landmarks):], 0.0,
                                              obs.dense.confidence_at(sigma_px))])
    used = fit.used & (conf > 0)
    return fit.vertices[used], pts[used], np.sqrt(conf[used]) / sigma_px


def fit_identity(model, camera: Camera, observations: list, sigma_px: float = 2.0,
                 rounds: int = 0, iterations: int = 3):
    """One identity for the landmarks of several frames of one person (step 2 of the module
    docstring): the mean of the frames' own landmark fits, then `rounds` rounds of the
    summed energy's MAP (one alpha, one prior). Returns alpha (n_id,) and per frame its code
    (pose and expression at that identity), None for a frame whose landmarks no face
    explains; none explained is a LandmarkError."""
    from ..camera import pose_to_camera

    fits, used_obs, kept = [], [], []
    for k, obs in enumerate(observations):
        try:
            fits.append(fit_landmarks_robust(model, camera, obs.landmarks, obs.confidence,
                                             sigma_px, dense=obs.dense, where=f"keyframe {k}"))
            used_obs.append(obs)
            kept.append(k)
        except LandmarkError:
            continue
    if not fits:
        raise LandmarkError("no keyframe's landmarks could be fitted")
    alpha = np.mean([f.code.alpha for f in fits], 0)
    for _ in range(rounds):
        fits = [fit_landmarks_robust(model, camera, o.landmarks, o.confidence, sigma_px,
                                     code=f.code, warm=True, dense=o.dense, identity=alpha)
                for o, f in zip(used_obs, fits, strict=True)]
        rows = [(*_landmark_rows(model, o, f, sigma_px), f.code)
                for o, f in zip(used_obs, fits, strict=True)]
        for _ in range(iterations):  # Gauss-Newton in alpha: J^T J + I (the prior)
            H, g = np.eye(model.n_id), alpha.copy()
            for ids, pts, w, code in rows:
                R, t = pose_to_camera(code.rotation, code.translation)
                P = model.shape(alpha, code.delta)[ids] @ R.T + t
                r = ((camera.project(P) - pts) * w[:, None]).ravel()
                dudP = projection_jacobian(camera, P) * w[:, None, None]
                B = model.id_basis[:, ids].astype(np.float64) @ R.T  # (n_id, n, 3)
                J = np.einsum("nij,knj->nik", dudP, B).reshape(2 * len(ids), -1)
                H += J.T @ J
                g += J.T @ r
            alpha = alpha - np.linalg.solve(H, g)
    codes = [None] * len(observations)
    for k, f in zip(kept, fits, strict=True):
        f.code.alpha = alpha.copy()
        codes[k] = f.code
    return alpha, codes


def encoder_identity(model, camera: Camera, observations: list, pool: list, init,
                     sigma_px: float = 2.0):
    """One identity for a clip from an encoder and the landmarks: the mean of the encoder's
    identities over the `pool` frames (up to KEPT_PER_KEYFRAME per keyframe: its
    frame-to-frame noise averages out, a prediction costs milliseconds) becomes the prior mean
    of each keyframe's landmark fit (`fit_landmarks(identity_prior=...)`: MoFA's estimate
    refined by the landmarks), and the clip's identity is the mean of those fits. Returns it
    and per keyframe its code (None where its landmarks no face explains)."""
    lay = model.layout()
    prior = np.mean([lay.split(x).alpha for x in np.atleast_2d(init(pool, camera))], 0)
    fits = []
    for k, obs in enumerate(observations):
        try:
            fits.append(fit_landmarks_robust(model, camera, obs.landmarks, obs.confidence,
                                             sigma_px, dense=obs.dense, identity_prior=prior,
                                             where=f"keyframe {k}").code)
        except LandmarkError:
            fits.append(None)
    kept = [c for c in fits if c is not None]
    if not kept:
        raise LandmarkError("no keyframe's landmarks could be fitted")
    alpha = np.mean([c.alpha for c in kept], 0)
    for c in kept:
        c.alpha = alpha.copy()
    return alpha, fits


def _photometric_keyframes(model, camera, tracked, keys, key_codes, alpha, fit_settings,
                           progress):
    """Opt (and the later stages asked for) on the keyframes as several images of one person,
    from their landmark codes: the clip's identity and albedo, each keyframe's code."""
    from .pipeline import Fitter

    lay = model.layout()
    picks = [(k, c) for k, c in zip(keys, key_codes, strict=True)
             if c is not None and _has_image(tracked[k])]
    X0 = np.stack([lay.join(dataclasses.replace(c, alpha=alpha)) for _, c in picks])
    stages = tuple(s for s in fit_settings.stages if s != "landmarks")
    result = Fitter(model, camera).fit([tracked[k].obs for k, _ in picks],
                                       dataclasses.replace(fit_settings, stages=stages),
                                       init=X0, progress=lambda m: None)
    progress(f"  photometric stages on {len(picks)} keyframes: "
             f"{result.log[-1]['seconds']:.1f} s")
    return lay.split(result.x[0]).alpha, result.albedo[0], result.x


def _per_frame(model, camera, tracked, alpha, settings: VideoSettings, fit_settings,
               show_bar: bool):
    """Step 3: per tracked frame its code (identity held): a forward pass, each frame from
    the previous one and tied to it, then `smoothing_sweeps` sweeps (backward, forward, ...)
    that refit each frame tied to both neighbours: Gauss-Seidel on the clip's whole energy
    (landmarks + the random-walk prior), so a frame is pulled by the frames after it too.
    Frames whose fit fails are reported; a gap (a failed or missing frame) breaks the chain."""
    from tqdm import tqdm

    lay = model.layout()
    n = len(tracked)
    codes, rms, missing = [None] * n, [None] * n, {}
    steps = (settings.delta_step, np.radians(settings.rotation_step_deg),
             settings.translation_step_mm)

    def linked(i: int, j: int) -> bool:
        return 0 <= j < n and codes[j] is not None and \
            abs(tracked[i].index - tracked[j].index) == settings.stride

    def solve(i: int, start, neighbours):
        obs = tracked[i].obs
        temporal = TemporalPrior(tuple(copy.deepcopy(c) for c in neighbours), *steps) \
            if neighbours else None
        return fit_landmarks_robust(model, camera, obs.landmarks, obs.confidence,
                                    fit_settings.sigma_px, code=copy.deepcopy(start),
                                    warm=start is not None, dense=obs.dense, identity=alpha,
                                    temporal=temporal, where=f"frame {tracked[i].index}")

    stopped = False
    bar = tqdm(total=n * (1 + settings.smoothing_sweeps), unit="frame", desc="fitting",
               disable=not show_bar, leave=False)
    try:
        for i in range(n):
            bar.update()
            prev = codes[i - 1] if linked(i, i - 1) else None
            try:
                f = solve(i, prev, [prev] if prev is not None else [])
            except MiFaceError as e:
                missing[tracked[i].index] = str(e)
                continue
            codes[i], rms[i] = f.code, f.rms_px
        for sweep in range(settings.smoothing_sweeps):
            for i in (range(n - 1, -1, -1) if sweep % 2 == 0 else range(n)):
                bar.update()
                neighbours = [codes[j] for j in (i - 1, i + 1) if linked(i, j)]
                if codes[i] is None or not neighbours:
                    continue
                try:
                    f = solve(i, codes[i], neighbours)
                except MiFaceError:
                    continue  # keep the forward pass's code
                codes[i], rms[i] = f.code, f.rms_px
    except KeyboardInterrupt:
        stopped = True
    finally:
        bar.close()
    done = [i for i in range(n) if codes[i] is not None]
    X = np.array([lay.join(codes[i]) for i in done]).reshape(len(done), lay.size)
    return [tracked[i].index for i in done], X, [rms[i] for i in done], missing, stopped


CONTACT_TILES = 12  # frames on the contact sheet
CONTACT_PX = 160


def write_clip_outputs(out, model, clip, fit: ClipFit, settings: VideoSettings,
                       fit_settings, progress=print, show_bar: bool = False,
                       overlay: bool = True) -> dict:
    """Write a clip's fit into the folder `out` and return its summary (clip.json):

    codes.npz          frame numbers, times, codes (F, size) and their parts, landmark RMS
    blendshapes.csv    expression weights and head angles per frame (Live Link Face layout)
    animation.glb      the neutral mesh, expression morph targets, their animation, the camera
    identity.ply/.obj  the person's neutral mesh with the fitted albedo
    overlay.mp4        the clip with the fit over it (with `overlay`; frames without a fit
                       as they are)
    contact_sheet.png  CONTACT_TILES fitted frames spread over the clip, fit over frame
    """
    import json

    from ..fileio import atomic_path, atomic_write_text
    from ..model.animation import write_gltf, write_live_link_csv
    from .pipeline import _jsonable

    lay = model.layout()
    a = fit.animation
    with atomic_path(out / "codes.npz") as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, frames=np.array(fit.frames), times=a.times, x=fit.x,
                                alpha=a.alpha, delta=a.delta, rotation=a.rotation,
                                translation=a.translation, landmark_rms_px=fit.landmark_rms_px,
                                layout=np.array(list(lay.sizes().items()), dtype=object)
                                .astype(str))
    write_live_link_csv(out / "blendshapes.csv", model, a)
    write_gltf(out / "animation.glb", model, a, fit.camera, colors=fit.albedo)
    neutral = model.shape(a.alpha, None)
    model.export_mesh(out / "identity.ply", neutral, fit.albedo)
    model.export_mesh(out / "identity.obj", neutral, fit.albedo)
    files = ["codes.npz", "blendshapes.csv", "animation.glb", "identity.ply", "identity.obj"]
    t0 = time.perf_counter()
    if overlay:
        files += _write_overlay(out, model, clip, fit, settings, progress, show_bar)
    seconds = {**fit.seconds, "overlay": time.perf_counter() - t0}
    summary = {
        "clip": str(clip.path), "model": model.name, "fps": clip.fps,
        "frames_fitted": len(fit.frames), "frames_missing": len(fit.missing),
        "missing": {str(k): v for k, v in fit.missing.items()},
        "decode_problems": clip.problems, "interrupted": fit.interrupted,
        "keyframes": fit.keyframes, "camera": dataclasses.asdict(fit.camera),
        "landmark_rms_px": {"mean": float(np.mean(fit.landmark_rms_px)),
                            "max": float(np.max(fit.landmark_rms_px))},
        "video_settings": dataclasses.asdict(settings),
        "settings": dataclasses.asdict(fit_settings), "seconds": seconds, "files": files}
    atomic_write_text(out / "clip.json", json.dumps(summary, indent=1, default=_jsonable))
    return summary


def _write_overlay(out, model, clip, fit: ClipFit, settings: VideoSettings, progress,
                   show_bar: bool) -> list[str]:
    """overlay.mp4 and contact_sheet.png: the frames decoded again, each fitted one with the
    raster render of its code blended over it. Returns the files written."""
    from tqdm import tqdm

    from ..data.images import area_resize, write_png
    from ..data.video import VideoWriter
    from ..fileio import atomic_path
    from ..integrators.render import render_fitted
    from .pipeline import OVERLAY_BLEND

    row = {f: i for i, f in enumerate(fit.frames)}
    sheet_frames = set(np.array(fit.frames)[_keyframe_picks(len(fit.frames),
                                                            CONTACT_TILES)].tolist())
    tiles = []
    last = fit.frames[-1]
    bar = tqdm(total=len(fit.frames), unit="frame", desc="overlay", disable=not show_bar,
               leave=False)
    cam = fit.camera
    with atomic_path(out / "overlay.mp4") as tmp, \
            VideoWriter(tmp, clip.fps / settings.stride, (cam.width, cam.height)) as video:
        frames = clip.frames(settings.start, last + 1, settings.stride, settings.max_size)
        try:
            for frame in frames:
                image = frame.image
                if frame.index in row:
                    i = row[frame.index]
                    V = model.shape(fit.animation.alpha, fit.animation.delta[i])
                    render = render_fitted(model, fit.x[i], V, cam, "raster", fit.albedo)
                    covered = render.sum(-1, keepdims=True) > 0
                    image = np.where(covered, OVERLAY_BLEND * render +
                                     (1 - OVERLAY_BLEND) * image, image)
                    bar.update()
                    if frame.index in sheet_frames:
                        tiles.append(area_resize(image, CONTACT_PX, round(
                            CONTACT_PX * cam.height / cam.width)))
                video.write(image)
        except KeyboardInterrupt:  # the video ends here; what was written is kept
            progress("interrupted: the overlay video ends at this frame")
    bar.close()
    if not tiles:
        return ["overlay.mp4"]
    columns = 4
    while len(tiles) % columns:
        tiles.append(np.zeros_like(tiles[0]))
    sheet = np.concatenate([np.concatenate(tiles[r:r + columns], 1)
                            for r in range(0, len(tiles), columns)], 0)
    write_png(out / "contact_sheet.png", sheet)
    return ["overlay.mp4", "contact_sheet.png"]
