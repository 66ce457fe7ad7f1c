"""sRGB <-> linear RGB (IEC 61966-2-1). The only place colour encodings are converted."""

from __future__ import annotations

import numpy as np


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, None)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def linear_to_srgb8(c: np.ndarray) -> np.ndarray:
    """Linear RGB (clipped to [0, 1]) -> sRGB-encoded uint8."""
    return np.round(np.clip(linear_to_srgb(c), 0.0, 1.0) * 255.0).astype(np.uint8)
