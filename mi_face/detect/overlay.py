"""A picture of what a detector found: boxes, the 68 points (dense points smaller) and the faces'
numbers."""

from __future__ import annotations

import numpy as np


def detection_overlay(image: np.ndarray, faces, min_size: float = 0.0) -> np.ndarray:
    """(H, W, 3) sRGB uint8: `image` (linear RGB) with each face's box and landmarks drawn,
    green for faces of at least `min_size` px, red for smaller ones, numbered largest first."""
    from PIL import Image, ImageDraw

    from ..data.color import linear_to_srgb8

    im = Image.fromarray(np.ascontiguousarray(linear_to_srgb8(np.asarray(image)[..., :3])))
    draw = ImageDraw.Draw(im)
    r = max(1.0, min(im.size) / 300)
    for k, f in enumerate(faces):
        colour = (40, 220, 60) if f.size >= min_size else (230, 40, 40)
        draw.rectangle(f.box, outline=colour, width=max(1, round(r)))
        if f.dense is not None:
            for x, y in f.dense:
                draw.point((x, y), fill=(250, 220, 40))
        for x, y in f.landmarks:
            draw.ellipse((x - r, y - r, x + r, y + r), fill=colour)
        draw.text((f.box[0] + 2 * r, f.box[1] + 2 * r), str(k), fill=colour)
    return np.asarray(im)
