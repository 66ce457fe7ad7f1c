"""One face followed through a clip's frames: detect it once, then follow it.

    tracker = FaceTracker(detector("mediapipe"), face=0)
    for frame in clip.frames():
        face, how = tracker(frame.image)   # Face or None; "detected", "tracked" or "lost"

The first frame, and every frame after the face was lost, runs the full detector and takes its
face K (0 = the largest) the first time; afterwards, of the faces about the lost face's size
(within a factor MAX_SCALE_STEP), the one overlapping its last box most, else the nearest (a
person who left and came back elsewhere); a face of another size is another person, and the
frame has no face. After RESTART_AFTER frames in a row without the face (a cut to another
shot) the tracker starts over: face K of the next frame with faces. Between
detections the detector's landmark model alone runs on the previous frame's box
(`landmarks_in`: MediaPipe's mesh on a crop around it, dlib's shape predictor from it), and
the box follows the landmarks: it moves and scales as they do. A tracked face is accepted
only if its landmarks moved plausibly since the last frame (their spread changed by less than
a factor MAX_SCALE_STEP, their centre by less than MAX_SHIFT_STEP of their spread); else it
is lost and the frame is detected again. A tracked frame skips the face detector: with dlib
that is most of the time (measured at 512 px: 8 ms a tracked frame against 113 ms a detected
one), with MediaPipe little (19 against 20-24 ms: its mesh graph finds the face in the crop
itself), but the face followed is the one chosen, not whichever the detector ranks first.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from . import Face, box_iou

MAX_SCALE_STEP = 1.5
MAX_SHIFT_STEP = 1.0
RESTART_AFTER = 15


def _centre_spread(points: np.ndarray) -> tuple[np.ndarray, float]:
    c = points.mean(0)
    return c, float(np.linalg.norm(points - c, axis=1).mean())


def _points(face: Face) -> np.ndarray:
    return face.landmarks[face.confidence > 0] if face.dense is None else face.dense




class FaceTracker:
    """Follows face `face` of the first frame with faces (see the module docstring)."""

    def __init__(self, detector, face: int = 0):
        self.detector, self.face = detector, face
        self.last: Face | None = None  # the face of the previous frame, None when lost
        self._box = None  # the last known box, kept while lost
        self._detected_once = False
        self._lost = 0  # frames in a row without the face

    def __call__(self, image: np.ndarray) -> tuple[Face | None, str]:
        if self.last is not None:
            face = self._follow(image)
            if face is not None:
                self.last = face
                return face, "tracked"
        if self._lost >= RESTART_AFTER:
            self._detected_once, self._lost = False, 0
        face = self._detect(image)
        self.last = face
        if face is None:
            self._lost += 1
            return None, "lost"
        self._box, self._lost = face.box, 0
        return face, "detected"

    def _follow(self, image: np.ndarray) -> Face | None:
        prev = self.last
        face = self.detector.landmarks_in(image, prev.box, prev.score)
        if face is None:
            return None
        (c0, s0), (c1, s1) = _centre_spread(_points(prev)), _centre_spread(_points(face))
        if not (s0 > 0 and 1 / MAX_SCALE_STEP < s1 / s0 < MAX_SCALE_STEP) or \
                np.linalg.norm(c1 - c0) > MAX_SHIFT_STEP * s0:
            return None
        if face.dense is None:
            # the predictor's box stays the detector's kind of box, moved with the points
            k = s1 / s0
            x0, y0, x1, y1 = prev.box
            corners = c1 + k * (np.array([[x0, y0], [x1, y1]]) - c0)
            face = dataclasses.replace(face, box=tuple(float(v) for v in corners.ravel()))
        self._box = face.box
        return face

    def _detect(self, image: np.ndarray) -> Face | None:
        faces = self.detector.detect(image)
        if not faces:
            return None
        if not self._detected_once:
            if self.face >= len(faces):
                return None  # face K is not in this frame yet
            self._detected_once = True
            return faces[self.face]
        # After a loss only a face of about the lost one's size can be it: the one overlapping
        # its last box most, else the nearest (a person who left and came back elsewhere).
        side = _side(self._box)
        alike = [f for f in faces if 1 / MAX_SCALE_STEP < _side(f.box) / side < MAX_SCALE_STEP]
        if not alike:
            return None
        best = max(alike, key=lambda f: box_iou(f.box, self._box))
        if box_iou(best.box, self._box) > 0:
            return best
        return min(alike, key=lambda f: np.linalg.norm(_centre(f.box) - _centre(self._box)))


def _side(box) -> float:
    return float(np.sqrt(max(box[2] - box[0], 1e-9) * max(box[3] - box[1], 1e-9)))


def _centre(box) -> np.ndarray:
    return np.array([(box[0] + box[2]) / 2, (box[1] + box[3]) / 2])
