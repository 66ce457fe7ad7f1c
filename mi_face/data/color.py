"""sRGB <-> linear RGB (IEC 61966-2-1). The only place colour encodings are converted."""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, None)
    return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)


def encoded_to_linear(raw: np.ndarray) -> np.ndarray:
    """sRGB-encoded uint8 or uint16 values -> linear float32, through a table of every code
    value (the same function as `srgb_to_linear`, a tenth of its time on a photo)."""
    raw = np.asarray(raw)
    if raw.dtype not in (np.uint8, np.uint16):
        raise TypeError(f"encoded_to_linear takes uint8 or uint16 values, not {raw.dtype}")
    return np.take(_decode_table(8 * raw.dtype.itemsize), raw)


@lru_cache(maxsize=2)
def _decode_table(bits: int) -> np.ndarray:
    top = 2 ** bits - 1
    return srgb_to_linear(np.arange(top + 1) / top).astype(np.float32)


# Linear values quantised to 16 bits index a table of 8-bit codes. A bin holds one code
# except the 255 bins that a code boundary cuts (marked -1); values in those are encoded
# exactly, so the result is the same as rounding `linear_to_srgb` (near zero a bin is 0.05
# of a code wide).
_BINS = 65535


@lru_cache(maxsize=1)
def _encode_table() -> np.ndarray:
    edges = linear_to_srgb(np.arange(_BINS + 2) / _BINS - 0.5 / _BINS)  # bin k's lower edge
    lo, hi = (np.round(np.clip(e, 0.0, 1.0) * 255.0) for e in (edges[:-1], edges[1:]))
    return np.where(lo == hi, lo, -1).astype(np.int16)


def linear_to_srgb8(c: np.ndarray) -> np.ndarray:
    """Linear RGB (clipped to [0, 1]; NaN as 0) -> sRGB-encoded uint8, by table (see
    `_encode_table`)."""
    c = np.asarray(c)
    t = c.astype(np.float32) * np.float32(_BINS)
    t += np.float32(0.5)
    np.fmax(t, 0.0, out=t)  # fmax / fmin: NaN becomes the bound
    np.fmin(t, _BINS, out=t)
    code = np.take(_encode_table(), t.astype(np.int32))
    exact = code < 0
    if exact.any():
        code[exact] = np.round(np.clip(linear_to_srgb(c[exact]), 0.0, 1.0) * 255.0)
    return code.astype(np.uint8)
