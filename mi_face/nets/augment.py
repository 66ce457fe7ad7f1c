"""Training-batch augmentations that the self-supervised loss can explain exactly.

Each one changes an image in a way the model-based decoder can reproduce with another code, so
the loss stays consistent without ground truth:
- mirroring: the mirror image of a face is another face of the same statistics (its landmarks
  are mirrored and re-ordered);
- a shift by whole pixels: the face moved in the frame, which pose explains (a small camera
  rotation; landmarks move with it; the vacated border repeats the edge pixels, background);
- per-channel gains: the image formation is linear in the light, so the SH light's colour
  explains a global colour change.
The evaluation metrics (geometry after similarity alignment) do not depend on any of them.
Every draw comes from (seed, step, k), so a resumed run repeats the augmented batches.
"""

from __future__ import annotations

import numpy as np


def augment(b: dict, seed: int, step: int, width: int, mirror: bool = False,
            shift: int = 0, gain: float = 0.0) -> dict:
    """The batch `b` (images (B, H, W, 3), landmarks (B, 68, 2) px, confidence (B, 68))
    mirrored (a random half; `b["mirrored"]` (B,) says which), shifted by up to `shift` px and
    scaled per channel by a gain in [1 - gain, 1 + gain], in place."""
    if mirror:
        mirror_half(b, np.random.default_rng([seed, step, 1]), width)
    if shift:
        shift_images(b, np.random.default_rng([seed, step, 2]), shift)
    if gain:
        g = np.random.default_rng([seed, step, 3]).uniform(1 - gain, 1 + gain,
                                                           (len(b["images"]), 1, 1, 3))
        b["images"] *= g.astype(b["images"].dtype)
    return b


def mirror_half(b: dict, rng: np.random.Generator, width: int) -> None:
    from ..data.landmarks2d import mirror_landmarks

    flip = rng.random(len(b["images"])) < 0.5
    b["mirrored"] = flip
    if flip.any():
        b["images"][flip] = b["images"][flip][:, :, ::-1]
        b["landmarks"][flip], b["confidence"][flip] = mirror_landmarks(
            b["landmarks"][flip], b["confidence"][flip], width)


def shift_images(b: dict, rng: np.random.Generator, shift: int) -> None:
    """Move each image by its own (dx, dy) in [-shift, shift] px; landmarks that leave the
    frame lose their confidence (a detector would not see them)."""
    _, H, W, _ = b["images"].shape
    d = rng.integers(-shift, shift + 1, (len(b["images"]), 2))
    for i, (dx, dy) in enumerate(d):
        rows = np.clip(np.arange(H) - dy, 0, H - 1)
        cols = np.clip(np.arange(W) - dx, 0, W - 1)
        b["images"][i] = b["images"][i][rows][:, cols]
        b["landmarks"][i] += np.array([dx, dy], dtype=b["landmarks"].dtype)
        u, v = b["landmarks"][i, :, 0], b["landmarks"][i, :, 1]
        inside = (u >= 0) & (u <= W) & (v >= 0) & (v <= H)
        b["confidence"][i] = np.where(inside, b["confidence"][i], 0)
