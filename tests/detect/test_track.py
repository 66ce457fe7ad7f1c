"""FaceTracker: detect once, follow the chosen face, detect again when it is lost."""

import numpy as np

from mi_face.detect import Face
from mi_face.detect.track import FaceTracker

RING = np.stack([np.cos(np.linspace(0, 2 * np.pi, 68, endpoint=False)),
                 np.sin(np.linspace(0, 2 * np.pi, 68, endpoint=False))], 1)


def face_at(cx, cy, r=30.0) -> Face:
    pts = np.array([cx, cy]) + r * RING
    return Face(box=(cx - r, cy - r, cx + r, cy + r), score=1.0, landmarks=pts,
                confidence=np.ones(68))


class Scripted:
    """A detector whose faces per frame are given: `detect` returns them all (largest first),
    `landmarks_in` the one overlapping the box (None where none does), and both count calls.
    The 'image' is the frame number."""

    dense = False

    def __init__(self, frames):
        self.frames, self.detections, self.follows = frames, 0, 0

    def detect(self, image):
        self.detections += 1
        return sorted(self.frames[int(image)], key=lambda f: -f.size)

    def landmarks_in(self, image, box, score=1.0):
        self.follows += 1
        cx, cy = (box[0] + box[2]) / 2, (box[1] + box[3]) / 2
        near = [f for f in self.frames[int(image)]
                if abs(f.landmarks.mean(0)[0] - cx) < 40 and abs(f.landmarks.mean(0)[1] - cy) < 40]
        return near[0] if near else None


def test_follows_the_chosen_face_and_detects_only_when_lost():
    # two people; face 1 (the smaller) walks right; it vanishes in frame 3 and returns in 5
    big = [face_at(300, 100, 50)] * 7
    walker = [face_at(100 + 10 * k, 100) for k in range(7)]
    frames = [[big[k]] + ([] if k in (3, 4) else [walker[k]]) for k in range(7)]
    det = Scripted(frames)
    tracker = FaceTracker(det, face=1)
    got = [tracker(k) for k in range(7)]
    hows = [h for _, h in got]
    assert hows == ["detected", "tracked", "tracked", "lost", "lost", "detected", "tracked"]
    for k in (0, 1, 2, 5, 6):  # never the other person, who is of another size
        assert np.allclose(got[k][0].landmarks, walker[k].landmarks)
    assert det.detections == 4


def test_an_implausible_jump_is_lost_and_a_cut_starts_over():
    from mi_face.detect.track import RESTART_AFTER

    a, b = face_at(100, 100), face_at(100, 100, r=90)  # three times larger: a cut
    det = Scripted([[a]] + [[b]] * (RESTART_AFTER + 2))
    tracker = FaceTracker(det)
    assert tracker(0)[1] == "detected"
    hows = [tracker(k)[1] for k in range(1, RESTART_AFTER + 3)]
    # refused as another face until RESTART_AFTER frames passed without a, then followed
    assert hows == ["lost"] * RESTART_AFTER + ["detected", "tracked"]


def test_no_face_at_all():
    tracker = FaceTracker(Scripted([[], []]))
    assert tracker(0) == (None, "lost") and tracker(1) == (None, "lost")
    # face K that is not in the frame is not there yet
    assert FaceTracker(Scripted([[face_at(50, 50)]]), face=2)(0) == (None, "lost")


def test_face_scaled():
    f = face_at(100, 50)
    g = f.scaled(0.5)
    np.testing.assert_allclose(g.landmarks, f.landmarks * 0.5)
    assert g.box == tuple(v * 0.5 for v in f.box) and g.size == 0.5 * f.size
