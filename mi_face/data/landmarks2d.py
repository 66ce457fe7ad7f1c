"""Detected 2D landmarks of an image: 68 iBUG points in pixels (OpenCV convention).

Accepted files:
- iBUG `.pts` (`version: 1`, `n_points: 68`, `{`, 68 lines `x y`, `}`), as written by the
  300-W annotations and most detectors; their coordinates count from 1 at the first pixel's
  centre (Matlab convention), so 0.5 is subtracted to reach continuous OpenCV coordinates
  where the first pixel's centre is at 0.5;
- plain text or `.npy` with a (68, 2) array (x y per row), a third column is a confidence;
- JSON: a list of 68 [x, y] (or [x, y, confidence]) pairs, or an object holding one under
  "landmarks" (optional "confidence": 68 numbers).
Plain text, .npy and JSON coordinates are taken as continuous pixel coordinates already.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ..errors import LandmarkError

N_POINTS = 68


def read_landmarks(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(68, 2) float64 pixel positions and (68,) confidences in [0, 1] from a file."""
    p = Path(path)
    if p.is_dir():
        raise LandmarkError(f"{p} is a folder, not a landmark file")
    if not p.is_file():
        raise LandmarkError(f"{p}: no such landmark file")
    try:
        if p.suffix.lower() == ".pts":
            pts, conf = _read_pts(p), None
            pts = pts - 0.5
        elif p.suffix.lower() == ".json":
            pts, conf = _read_json(p)
        elif p.suffix.lower() == ".npy":
            pts, conf = _split(np.load(p, allow_pickle=False))
        else:
            pts, conf = _split(np.loadtxt(p, ndmin=2))
    except LandmarkError as e:
        raise e if str(e).startswith(str(p)) else LandmarkError(f"{p}: {e}") from None
    except (OSError, ValueError, TypeError, KeyError, json.JSONDecodeError) as e:
        raise LandmarkError(f"{p}: not a readable landmark file ({e})") from None
    return check_landmarks(pts, conf, str(p))


def _read_pts(p: Path) -> np.ndarray:
    """An iBUG .pts file: its points between '{' and '}' after the `version` and `n_points`
    header; or, as some copies of 300-W have them, the `x y` lines alone."""
    text = p.read_text(encoding="utf-8", errors="replace")
    if "{" in text and "}" in text:
        body = text[text.index("{") + 1: text.rindex("}")]
    elif "{" in text or "}" in text or "version" in text:
        raise LandmarkError(f"{p}: an iBUG .pts file needs its points between '{{' and '}}'")
    else:
        body = text
    rows = [line.split() for line in body.splitlines() if line.strip()]
    if not rows or any(len(r) != 2 for r in rows):
        raise LandmarkError(f"{p}: a .pts file holds one `x y` pair per line")
    return np.array(rows, dtype=np.float64)


def _read_json(p: Path):
    data = json.loads(p.read_text(encoding="utf-8"))
    conf = None
    if isinstance(data, dict):
        conf = data.get("confidence")
        data = data["landmarks"]
    pts, c2 = _split(np.asarray(data, dtype=np.float64))
    return pts, conf if conf is not None else c2


def _split(a: np.ndarray):
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3):
        raise LandmarkError(f"landmarks must be (68, 2) or (68, 3), got {a.shape}")
    return a[:, :2], (a[:, 2] if a.shape[1] == 3 else None)


def check_landmarks(pts, conf=None, where: str = "landmarks", image_shape=None):
    """Validate count, finiteness, confidences and (given the image's (H, W)) that the points
    lie inside the image; returns (pts, conf)."""
    pts = np.asarray(pts, dtype=np.float64)
    if pts.shape != (N_POINTS, 2):
        raise LandmarkError(f"{where}: expected {N_POINTS} landmarks (iBUG 68-point layout), "
                            f"got {pts.shape[0] if pts.ndim == 2 else pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise LandmarkError(f"{where}: landmarks hold NaN or inf")
    conf = np.ones(N_POINTS) if conf is None else np.asarray(conf, dtype=np.float64).ravel()
    if conf.shape != (N_POINTS,) or not np.all(np.isfinite(conf)) or conf.min() < 0 \
            or conf.max() > 1:
        raise LandmarkError(f"{where}: confidences must be {N_POINTS} numbers in [0, 1]")
    if image_shape is not None:
        H, W = image_shape[:2]
        outside = (pts[:, 0] < 0) | (pts[:, 0] > W) | (pts[:, 1] < 0) | (pts[:, 1] > H)
        if outside.sum() > N_POINTS // 4:
            raise LandmarkError(f"{where}: {int(outside.sum())} of {N_POINTS} landmarks lie "
                                f"outside the {W}x{H} image; is this the right file or image?")
    return pts, conf


def write_pts(path: str | os.PathLike, pts: np.ndarray) -> None:
    """Write (68, 2) continuous pixel coordinates as an iBUG .pts file (1-based)."""
    from ..fileio import atomic_write_text

    rows = "\n".join(f"{x + 0.5:.3f} {y + 0.5:.3f}" for x, y in np.asarray(pts))
    atomic_write_text(path, f"version: 1\nn_points: {len(pts)}\n{{\n{rows}\n}}\n")


def _mirror_order() -> np.ndarray:
    """Index j of the iBUG point that point i becomes in the mirror image (left <-> right)."""
    pairs = [(i, 16 - i) for i in range(8)]  # jaw
    pairs += [(17 + i, 26 - i) for i in range(5)]  # eyebrows
    pairs += [(31, 35), (32, 34)]  # nostrils
    pairs += [(36, 45), (37, 44), (38, 43), (39, 42), (40, 47), (41, 46)]  # eyes
    pairs += [(48, 54), (49, 53), (50, 52), (55, 59), (56, 58)]  # outer lips
    pairs += [(60, 64), (61, 63), (65, 67)]  # inner lips
    order = np.arange(N_POINTS)
    for a, b in pairs:
        order[a], order[b] = b, a
    return order


MIRROR = _mirror_order()


def mirror_landmarks(pts: np.ndarray, conf: np.ndarray, width: int):
    """Landmarks (..., 68, 2) and confidences (..., 68) of the horizontally mirrored image.

    x -> width - x in continuous coordinates, and each point takes its mirror partner's place
    (the left eye's corner becomes the right eye's)."""
    out = np.array(pts, dtype=np.float32)[..., MIRROR, :]
    out[..., 0] = width - out[..., 0]
    return out, np.asarray(conf)[..., MIRROR]
