"""Image files: read to linear float RGB, write EXR (linear) and PNG (sRGB), atomically.

Colour handling is explicit: 8/16-bit PNG and JPEG are sRGB-encoded and are linearised on
read; EXR, HDR and PFM are linear radiance and are read as they are. PNG and JPEG are decoded
by Pillow, which refuses a truncated file (libjpeg alone fills the missing part with grey and
only warns), applies the EXIF orientation, and converts greyscale, palette, RGBA, CMYK and
16-bit images to RGB.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import ImageError
from ..fileio import atomic_path
from .color import encoded_to_linear, linear_to_srgb8, srgb_to_linear

LINEAR_SUFFIXES = {".exr", ".hdr", ".pfm", ".rgbe"}
ENCODED_SUFFIXES = {".png", ".jpg", ".jpeg", ".ppm", ".pgm", ".bmp", ".tif", ".tiff", ".webp"}
IMAGE_SUFFIXES = LINEAR_SUFFIXES | ENCODED_SUFFIXES
# zlib level of written PNGs: 1 writes a 512 px photo in a third of the time of the default
# (5) for files about 10 % larger (measured: 42 against 124 ms, 464 against 425 kB).
PNG_COMPRESSION = 1


def read_image(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) float32 linear RGB. Grey images are expanded; alpha is dropped."""
    return read_image_bounded(path, None)[0]


def read_image_bounded(path: str | os.PathLike,
                       max_size: int | None) -> tuple[np.ndarray, float]:
    """`read_image` with the longer side reduced to at most `max_size` pixels (None: as it
    is), and the scale applied (new / old size, 1.0 when unchanged). The reduction averages
    pixel areas in linear RGB, so continuous pixel coordinates scale by the same factor; a
    large JPEG is decoded at a reduced size in the first place (libjpeg's DCT scaling), so
    memory and time stay bounded by `max_size`, not by the photo's pixels."""
    from ..backend import mi

    path = Path(path)
    suffix = path.suffix.lower()
    if path.is_dir():
        raise ImageError(f"{path} is a folder, not an image file")
    if not path.exists():
        raise ImageError(f"{path}: no such image file")
    if suffix not in IMAGE_SUFFIXES:
        raise ImageError(f"{path}: unsupported image type {suffix!r} (PNG, JPEG, PPM, BMP, TIFF, "
                         "WebP, EXR, HDR, PFM)")
    if not path.is_file():
        raise ImageError(f"{path} is not a regular file")
    if path.stat().st_size == 0:
        raise ImageError(f"{path}: empty file")
    if suffix in ENCODED_SUFFIXES:
        raw, full_size = _decode_encoded(path, max_size)
    else:
        try:
            bmp = mi.Bitmap(str(path))
        except Exception as e:  # noqa: BLE001 - Mitsuba raises RuntimeError subclasses
            raise ImageError(f"{path}: cannot decode image ({str(e).splitlines()[0]})") from None
        raw = np.array(bmp, copy=True)
        full_size = max(raw.shape[:2]) if raw.ndim >= 2 else 0
    if raw.size == 0:
        raise ImageError(f"{path}: image has no pixels")
    if raw.ndim == 2:
        raw = raw[..., None]
    channels = raw.shape[2]
    if channels not in (1, 2, 3, 4):
        raise ImageError(f"{path}: {channels} channels; expected grey, RGB or RGBA")
    raw = raw[..., :3] if channels >= 3 else np.repeat(raw[..., :1], 3, axis=2)
    if raw.dtype in (np.uint8, np.uint16):  # integer codes are sRGB-encoded
        img = encoded_to_linear(raw)
    else:
        img = raw.astype(np.float64)
        if suffix in ENCODED_SUFFIXES:
            img = srgb_to_linear(img)
    if not np.all(np.isfinite(img)):
        raise ImageError(f"{path}: image holds NaN or inf values")
    img = img.astype(np.float32)
    if max_size is None or full_size <= max_size:
        return img, 1.0
    reduce = max_size / max(img.shape[:2])  # of what was decoded (a JPEG: already smaller)
    H, W = (max(1, round(n * reduce)) for n in img.shape[:2])
    return area_resize(img, W, H), max_size / full_size


def area_resize(img: np.ndarray, width: int, height: int) -> np.ndarray:
    """(H, W, 3) linear image averaged down to (height, width), channel by channel."""
    from PIL import Image

    return np.stack([np.asarray(Image.fromarray(np.ascontiguousarray(img[..., c])).resize(
        (width, height), Image.Resampling.BOX), dtype=np.float32) for c in range(3)], -1)


def resample_square(img: np.ndarray, origin, side: float, size: int) -> np.ndarray:
    """(size, size, 3) float32: the square of `side` px with its top-left corner at `origin`
    (x, y) in continuous pixel coordinates, resampled bilinearly (zeros outside the image).
    A square much larger than `size` is first averaged down, so that the bilinear taps do not
    skip pixels."""
    from PIL import Image

    reduce = int(side // (2 * size))
    if reduce >= 2:
        H, W = img.shape[:2]
        img = area_resize(img, max(1, W // reduce), max(1, H // reduce))
        origin, side = (origin[0] / reduce, origin[1] / reduce), side / reduce
    x0, y0 = origin
    return np.stack([np.asarray(Image.fromarray(np.ascontiguousarray(img[..., c], np.float32))
                                .transform((size, size), Image.Transform.EXTENT,
                                           (x0, y0, x0 + side, y0 + side),
                                           Image.Resampling.BILINEAR), np.float32)
                     for c in range(3)], -1)


def gaussian_blur(img: np.ndarray, sigma_px: float) -> np.ndarray:
    """(H, W, C) image convolved with a Gaussian of `sigma_px` pixels (separable, taps out to
    3 sigma, edges extended); float32. Written out in numpy: scipy.ndimage's import alone
    costs a cold fit more than half a second."""
    img = np.asarray(img, dtype=np.float32)
    if sigma_px <= 0:
        return img
    r = max(int(np.ceil(3 * sigma_px)), 1)
    taps = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma_px) ** 2)
    taps = (taps / taps.sum()).astype(np.float32)
    for axis in (0, 1):
        p = np.moveaxis(np.pad(img, [(r, r) if a == axis else (0, 0) for a in range(img.ndim)],
                               mode="edge"), axis, 0)
        n = img.shape[axis]
        img = np.moveaxis(sum(w * p[k:k + n] for k, w in enumerate(taps)), 0, axis)
    return np.ascontiguousarray(img)


FULL_FRAME_DIAGONAL_MM = float(np.hypot(36.0, 24.0))  # what "35 mm equivalent" refers to


def exif_focal_px(path: str | os.PathLike) -> float | None:
    """The focal length in pixels of the photo's own size from its EXIF 35 mm equivalent
    focal length (FocalLengthIn35mmFilm, CIPA: scaled to a 36 x 24 mm frame's diagonal), or
    None when the file has none (the physical focal length alone needs the sensor's size)."""
    from PIL import Image

    try:
        with Image.open(path) as im:
            f35 = im.getexif().get_ifd(0x8769).get(0xA405)
            w, h = im.size
    except (OSError, ValueError, SyntaxError):
        return None
    if not f35 or float(f35) <= 0:
        return None
    return float(f35) * float(np.hypot(w, h)) / FULL_FRAME_DIAGONAL_MM


def _decode_encoded(path: Path, max_size: int | None) -> tuple[np.ndarray, int]:
    """PNG / JPEG pixels as uint8 or uint16 (H, W, C), upright, C in (1, 3), and the longer
    side of the full-size image (a JPEG may be decoded smaller, down to 2 x `max_size`)."""
    from PIL import Image, ImageOps

    try:
        with Image.open(path) as im:
            full = max(im.size)
            if max_size is not None and im.format == "JPEG" and full > 2 * max_size:
                im.draft(im.mode, (2 * max_size, 2 * max_size))  # DCT-domain reduction
            im = ImageOps.exif_transpose(im)  # the camera's orientation tag, applied
            im.load()  # raises for a truncated file
            if im.mode in ("I;16", "I;16B", "I;16L", "I"):
                return np.clip(np.array(im), 0, 65535).astype(np.uint16), full
            return np.array(im.convert("L" if im.mode in ("1", "L", "LA") else "RGB")), full
    except Image.DecompressionBombError as e:
        raise ImageError(f"{path}: too many pixels to read ({e})") from None
    except (OSError, ValueError, SyntaxError) as e:
        raise ImageError(f"{path}: cannot decode image ({str(e).splitlines()[0]})") from None


def _check(image: np.ndarray) -> np.ndarray:
    img = np.asarray(image, dtype=np.float32)
    if img.ndim == 2:
        img = img[..., None]
    if img.ndim != 3 or img.shape[2] not in (1, 3, 4) or img.shape[0] == 0 or img.shape[1] == 0:
        raise ImageError(f"cannot write an image of shape {np.shape(image)}")
    return img


def write_exr(path: str | os.PathLike, image: np.ndarray) -> None:
    """Linear float image -> OpenEXR (half precision is not used: values stay exact)."""
    from ..backend import mi

    img = _check(image)
    with atomic_path(path) as tmp:
        mi.Bitmap(np.ascontiguousarray(img)).write(str(tmp))


def write_png(path: str | os.PathLike, image: np.ndarray) -> None:
    """Linear image -> sRGB-encoded 8-bit PNG (clipped to [0, 1])."""
    from ..backend import mi

    img = _check(image)
    data = linear_to_srgb8(img[..., :3] if img.shape[2] >= 3 else np.repeat(img, 3, axis=2))
    with atomic_path(path) as tmp:
        mi.Bitmap(np.ascontiguousarray(data), mi.Bitmap.PixelFormat.RGB).write(
            str(tmp), quality=PNG_COMPRESSION)


def write_image(path: str | os.PathLike, image: np.ndarray) -> None:
    """By extension: .exr linear, .png sRGB."""
    suffix = Path(path).suffix.lower()
    if suffix == ".exr":
        write_exr(path, image)
    elif suffix == ".png":
        write_png(path, image)
    else:
        raise ImageError(f"{path}: write .exr or .png, not {suffix!r}")


def auto_expose(img: np.ndarray) -> np.ndarray:
    """Scale so the 99th percentile of the lit pixels sits at 0.9 (display only)."""
    lit = img[img.max(axis=-1) > 0]
    p = np.percentile(lit, 99) if lit.size else 1.0
    return img * (0.9 / max(p, 1e-8))
