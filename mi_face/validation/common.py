"""Shared measurements of the validation study: Monte Carlo noise, masked ratios, meshes."""

from __future__ import annotations

import numpy as np
from scipy import ndimage


def sphere_model(radius: float = 60.0, subdivisions: int = 5, albedo=(0.6, 0.45, 0.35)):
    """A diffuse icosphere as a rigid model (outward winding)."""
    import trimesh

    from ..model.face_model import FaceModel

    s = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return FaceModel.rigid("sphere", s.vertices, s.faces, np.asarray(albedo))


def interior(mask: np.ndarray, pixels: int = 1) -> np.ndarray:
    """The mask without its border pixels (partly covered in the path tracer's film)."""
    return ndimage.binary_erosion(mask, iterations=pixels)


def noise_and_mean(a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> dict:
    """From two renders with independent seeds: the mean image over the mask and the 1-sigma
    Monte Carlo noise per pixel and of the masked mean, both relative to the mean."""
    m = 0.5 * (a + b)
    mean = m[mask].mean(0)
    per_pixel = (a - b)[mask].std(0) / np.sqrt(2)  # one render's per-pixel sigma
    n = max(int(mask.sum()), 1)
    return {"mean": mean, "pixel_noise": per_pixel / np.maximum(mean, 1e-12),
            "mean_noise": per_pixel / np.sqrt(2 * n) / np.maximum(mean, 1e-12)}


def luminance(img: np.ndarray) -> np.ndarray:
    return img @ np.array([0.2126, 0.7152, 0.0722])


def relative_error(test: np.ndarray, truth: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Signed per-pixel luminance error (test - truth) relative to the truth's mean over the
    mask (bounded in dark pixels), 0 off the mask."""
    lt, lr = luminance(test), luminance(truth)
    scale = max(float(lr[mask].mean()), 1e-12) if mask.any() else 1.0
    return np.where(mask, (lt - lr) / scale, 0.0)


def rounded(obj, digits: int = 5):
    """JSON-ready copy with numpy arrays as rounded lists."""
    if isinstance(obj, dict):
        return {k: rounded(v, digits) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, digits) for v in obj]
    if isinstance(obj, np.ndarray):
        return np.round(obj.astype(np.float64), digits).tolist()
    if isinstance(obj, (np.floating, float)):
        return round(float(obj), digits)
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def error_stats(test: np.ndarray, a: np.ndarray, b: np.ndarray, mask: np.ndarray) -> dict:
    """Luminance error of `test` against the mean of two path-traced renders a, b with
    independent seeds, over `mask`, relative to the truth's mean luminance there (per-pixel
    ratios explode in dark pixels such as nostrils): the signed mean (the bias of the region's
    brightness), the RMS, and the RMS with the Monte Carlo noise removed (sqrt(RMS^2 -
    noise^2), the noise of the mean render taken from (a - b) / 2), i.e. the modelling error a
    noise-free path tracer would show."""
    if not mask.any():
        return {"signed": None, "rms": None, "rms_denoised": None, "noise": None, "pixels": 0}
    truth = luminance(0.5 * (a + b))[mask]
    scale = max(float(truth.mean()), 1e-12)
    e = (luminance(test)[mask] - truth) / scale
    noise = 0.5 * (luminance(a) - luminance(b))[mask] / scale
    rms, nrms = float(np.sqrt(np.mean(e * e))), float(np.sqrt(np.mean(noise * noise)))
    return {"signed": float(e.mean()), "rms": rms,
            "rms_denoised": float(np.sqrt(max(rms * rms - nrms * nrms, 0.0))),
            "noise": nrms, "pixels": int(e.size)}


def mitsuba_sh(env) -> np.ndarray:
    """(3, 9) radiance SH of an Environment as Mitsuba's envmap emitter reconstructs it
    (bilinear texel interpolation included), so SH-lit renders see the path tracer's light."""
    from ..backend import mi
    from ..integrators.sh_plugin import environment_sh

    return environment_sh(mi.load_dict({"type": "scene", "emitter": env.emitter()}), 256)


def box_filtered_raster(raster, x, camera, factor: int = 3, occlusion=None):
    """The raster image integrated over each pixel's area (factor^2 samples, box filter),
    matching the path tracer's box-filtered film; and the covered share of each pixel.
    `occlusion` as for `RasterIntegrator.render`."""
    hi = camera.scaled(camera.width * factor, camera.height * factor)
    r = raster.render(x, hi, occlusion=occlusion)
    H, W = camera.height, camera.width
    img = np.array(r.image, dtype=np.float32)[0].reshape(H, factor, W, factor, 3).mean((1, 3))
    cover = r.mask[0].reshape(H, factor, W, factor).mean((1, 3))
    return img, cover
