"""The images and landmark files of a fit, read and checked: `read_observations`."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..camera import Camera
from ..errors import ConfigError
from .problem import DensePoints, Observation

MIN_IMAGE_PX = 16
# Photos are fitted with their longer side at most this long: the fit's accuracy is bounded
# by the model and the landmarks long before, and memory and time stay bounded (an 8000 px
# photo took 161 s and 12 GB at full size). docs/notes/fitting-log.md says what the outputs
# are then.
MAX_FIT_PX = 1024
# Without an EXIF focal length: the vertical field of view of a 54 mm lens (35 mm equivalent)
# on a portrait, 2 atan(12 / 54) = 25 degrees, the usual portrait focal length and the camera
# of mi_face's synthetic corpora (docs/notes/fitting-log.md).
DEFAULT_FOV_DEG = 25.0


def read_observations(images: list, landmark_files: list | None = None,
                      fov_y_deg: float | None = None, max_size: int | None = MAX_FIT_PX
                      ) -> tuple[list[Observation], Camera, list[float]]:
    """One Observation per image file (sRGB PNG/JPEG or linear EXR), with the landmarks of
    the matching file (iBUG .pts, (68, 2) text or JSON) when given, their common camera, and
    each image's scale: images whose longer side exceeds `max_size` are reduced to it
    (`read_image_bounded`), their landmarks scaled alike, so outputs come at the reduced size.
    The camera's focal length is the photo's EXIF 35 mm equivalent when it has one and
    `fov_y_deg` is None, else the vertical field of view `fov_y_deg` (default
    DEFAULT_FOV_DEG)."""
    from ..data.images import exif_focal_px, read_image_bounded
    from ..data.landmarks2d import check_landmarks, read_landmarks

    if landmark_files and len(landmark_files) != len(images):
        raise ConfigError(f"{len(images)} images but {len(landmark_files)} landmark files; "
                          "give one landmark file per image")
    observations, camera, scales = [], None, []
    for i, path in enumerate(images):
        img, scale = read_image_bounded(path, max_size)
        H, W = img.shape[:2]
        if min(H, W) < MIN_IMAGE_PX:
            raise ConfigError(f"{path}: {W}x{H} is too small to fit a face")
        focal = exif_focal_px(path) if fov_y_deg is None else None
        cam = Camera(W, H, focal * scale, focal * scale, W / 2, H / 2) if focal else \
            Camera.from_fov(W, H, DEFAULT_FOV_DEG if fov_y_deg is None else fov_y_deg)
        if camera is not None and cam != camera:
            raise ConfigError("all images of one fit must have the same size and focal length "
                              "(give --fov to use one field of view for all)")
        camera = cam
        pts = conf = None
        if landmark_files:
            pts, conf = read_landmarks(landmark_files[i])
            pts, conf = check_landmarks(pts * scale, conf, landmark_files[i], img.shape)
        observations.append(Observation(img, pts, conf))
        scales.append(scale)
    return observations, camera, scales


# A detected face whose box is smaller than this (px) is reported, not fitted: its 68 points
# are a few pixels apart, below what the landmark stage can resolve into a shape.
MIN_FACE_PX = 64


def fit_detector(name: str, model):
    """The detector a fit of `model` uses: the backend `name`, or for "auto" MediaPipe's dense
    points when it is installed and the model has a correspondence for it (on path-traced ICT
    faces with eyes they take the default fit to 39 % of the mean face's error removed where
    dlib's 68 points reach 16 %, at a twentieth of dlib's time; docs/notes/fitting-log.md),
    else dlib's 68 points, else MediaPipe (whose points then need the model's correspondence:
    `detector_correspondence` says how to make it); neither installed is one error saying how
    to install one."""
    from .. import detect

    if name != "auto":
        if name not in detect.BACKENDS:
            raise ConfigError(f"unknown detector {name!r}; choose from auto, "
                              f"{', '.join(detect.BACKENDS)}")
        return detect.detector(name)
    from ..detect.correspondence import correspondence_file

    installed = detect.available()
    if "mediapipe" in installed and correspondence_file(model, "mediapipe") is not None:
        return detect.detector("mediapipe")
    if "dlib" in installed:  # without a correspondence for this model: dlib's 68 points
        return detect.detector("dlib")
    if "mediapipe" in installed:
        return detect.detector("mediapipe")
    raise detect.DetectorMissing(
        f"no face detector is installed; {detect.INSTALL_HINT_DENSE} (MediaPipe, preferred) "
        f"or {detect.INSTALL_HINT.split(': ', 1)[1]} (dlib)")


def detector_correspondence(model, detector):
    """The model's dense correspondence for a dense `detector` (its `dense` attribute), else
    None; a dense detector without one for this model is a ConfigError saying how to make
    it."""
    if detector is None or not getattr(detector, "dense", False):
        return None
    from ..detect.correspondence import load_correspondence

    return load_correspondence(model, detector.name)


def detected_observation(obs: Observation, face, correspondence) -> Observation:
    """`obs` with a detected face's points: its dense points at the model's correspondence
    where it has them, *instead of* its 68 (a dense detector's 68 are its own mesh points
    picked by a map: they add that map's error and nothing else, measured in
    docs/notes/fitting-log.md), else its 68."""
    dense = None if correspondence is None else dense_points(face, correspondence)
    confidence = face.confidence if dense is None else np.zeros(len(face.confidence))
    return dataclasses.replace(obs, landmarks=face.landmarks, confidence=confidence,
                               dense=dense)


def dense_points(face, correspondence) -> DensePoints | None:
    """The dense points of a detected `face` at the vertices of the model's `correspondence`
    (`detect.correspondence`), None for a face without dense points."""
    if face.dense is None:
        return None
    on = correspondence.used
    return DensePoints(uv=np.asarray(face.dense, np.float64)[on],
                       vertices=correspondence.vertices[on],
                       weight=correspondence.weights()[on],
                       sigma_px=correspondence.sigma_share * face.size)


def detected_people(observations: list[Observation], names: list[str], detector,
                    face: int | None = None, min_size: float = MIN_FACE_PX,
                    progress=print, correspondence=None
                    ) -> list[tuple[list[str], list[Observation]]]:
    """The people to fit when no landmark file is given: (output names, observations) each.

    One image: every face of at least `min_size` px, largest first, each a person of its own
    named NAME.face<k> (`face` picks one). Several images (one person): face `face` (default
    the largest) of each. Faces too small are reported through `progress`; an image without
    a usable face is a `LandmarkError`. With the model's dense `correspondence` a dense
    detector's points replace the 68 (`detected_observation`)."""
    from ..errors import LandmarkError

    per_image = []
    for name, obs in zip(names, observations, strict=True):
        faces = detector.detect(obs.image)
        big = [f for f in faces if f.size >= min_size]
        for k, f in enumerate(faces):
            if f.size < min_size:
                x0, y0, _, _ = f.box
                progress(f"{name}: face {k} at ({x0:.0f}, {y0:.0f}) is {f.size:.0f} px, too "
                         f"small to fit (at least {min_size:.0f} px); left out")
        if not big:
            raise LandmarkError(f"{name}: no face found" if not faces else
                                f"{name}: every face found is smaller than {min_size:.0f} px")
        if face is not None and face >= len(big):
            raise LandmarkError(f"{name}: --face {face}, but {len(big)} face(s) were found")
        per_image.append([detected_observation(obs, f, correspondence) for f in big])
    if len(observations) == 1:
        faces = per_image[0]
        picked = range(len(faces)) if face is None else [face]
        return [([f"{names[0]}.face{k}"], [faces[k]]) for k in picked]
    k = face or 0
    return [(list(names), [faces[k] for faces in per_image])]
