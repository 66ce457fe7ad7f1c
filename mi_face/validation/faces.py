"""Study 3: faces. What shadows, interreflection, point sampling and backface-culling
visibility cost on a real face geometry, as the head turns (yaw 0..60 degrees).

- raster vs path under the same light (the SH light of a real HDR map, turned into a
  non-negative environment map; the raster uses the SH of exactly that map): the cost of
  ignoring cast shadows and interreflection, by face part;
- point vs raster at the projected vertices: the cost of shading points instead of pixels
  (|difference| of luminance relative to the mean, at vertices both visibility tests keep);
- the same with the visibility transfer (`integrators/transfer.py`): the face's own shadows,
  and shadows plus one bounce of interreflection: how much of the gap each closes, by part;
- backface culling vs z-buffer visibility: the share of vertices the point integrator takes
  as visible that the z-buffer hides (self-occlusion by the nose, brows, cheeks), and the
  share it wrongly drops.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..backend import dr
from ..camera import Camera
from ..data.images import auto_expose, read_image, write_png
from ..integrators import path
from ..integrators.point import PointIntegrator, code_tensor
from ..integrators.raster import RasterIntegrator
from ..integrators.transfer import OcclusionCaster
from ..lighting import envmap_to_sh, radiance_to_gamma
from ..model.regions import part_regions
from .common import box_filtered_raster, error_stats, interior, mitsuba_sh, relative_error
from .report import error_map

PARTS = ("eyes", "nose_sides", "mouth", "cheeks")


def study_lighting(envmap_file) -> tuple[np.ndarray, path.Environment]:
    """gamma of the map's 3-band SH, and the non-negative SH environment both renderers see:
    the raster uses the SH re-projected from the clamped map, so the light is identical."""
    if envmap_file is None:
        g = np.zeros((3, 9))
        g[:, 0], g[:, 2], g[:, 1] = 2.5, 0.6, 0.4
    else:
        g = radiance_to_gamma(envmap_to_sh(read_image(envmap_file)))
        g = g * (2.5 / max(g[:, 0].mean(), 1e-6))  # comparable exposure for every map
    env = path.Environment.from_gamma(g, 128, 256)
    return radiance_to_gamma(mitsuba_sh(env)), env


def pixel_parts(model, regions: dict, tri: np.ndarray, bary: np.ndarray) -> dict:
    """Pixel masks of face parts: a pixel belongs to the part of its dominant corner."""
    hit = tri >= 0
    corner = np.take_along_axis(model.triangles[np.maximum(tri, 0)],
                                bary.argmax(-1)[..., None], -1)[..., 0]
    return {k: hit & m[corner] for k, m in regions.items()}


def run_model(model, out, yaws, size: int, spp: int, envmap_file, tag: str) -> dict:
    camera = Camera.from_fov(size, size, 25)
    gamma, env = study_lighting(envmap_file)
    point = PointIntegrator(model)
    raster = RasterIntegrator(model, point)
    regions = part_regions(model.mean_shape, model.landmarks)
    face = model.face_mask
    layout = model.layout()
    caster = OcclusionCaster(model.triangles, model.n_vertices, rays=256)
    rows = []
    for yaw in yaws:
        code = layout.default()
        code.rotation = np.radians([0.0, yaw, 0.0])
        code = dataclasses.replace(code, gamma=gamma)
        x = code_tensor(layout, code)
        r = raster.render(x, camera)
        img, cover = box_filtered_raster(raster, x, camera)
        scene = path.face_scene(model, code, camera, env, spp=spp, max_depth=8)
        a, b = path.render(scene, seed=1), path.render(scene, seed=2)
        truth = 0.5 * (a + b)
        px_face = pixel_parts(model, {"face": face}, r.triangle_id[0], r.barycentrics[0])
        mask = interior(r.mask[0] & (a.sum(-1) > 0)) & px_face["face"] & (cover == 1)
        signed = relative_error(img, truth, mask)
        parts = pixel_parts(model, regions, r.triangle_id[0], r.barycentrics[0])
        pts = point.render(x, camera)
        P, n = np.array(dr.detach(pts.position)).T, np.array(dr.detach(pts.normal)).T
        transferred = {
            kind: box_filtered_raster(raster, x, camera, occlusion=caster.occlusion(
                P, n, albedo=np.array(dr.detach(pts.albedo)).T if kind == "bounce" else None))[0]
            for kind in ("shadows", "bounce")}
        by_part = {"": {}, "shadows": {}, "bounce": {}}
        for k in ("face", *PARTS):
            m = mask & (px_face["face"] if k == "face" else parts.get(k, np.zeros_like(mask)))
            if m.sum() >= 4:
                by_part[""][k] = error_stats(img, a, b, m)
                for kind, test in transferred.items():
                    by_part[kind][k] = error_stats(test, a, b, m)

        # Points: shaded vertices against the raster at their pixels, visibility rules.
        uv = np.array(dr.detach(pts.uv)).T
        col = np.array(dr.detach(pts.color)).T
        backface = np.array(pts.visible) & face
        zbuf = raster.vertex_visibility(P) & face & _inside(uv, camera)
        both = backface & zbuf
        ij = np.floor(uv[both]).astype(int)
        keep = interior(r.mask[0], 2)[ij[:, 1], ij[:, 0]]
        point_img = np.array(r.image, dtype=np.float32)[0]  # raster at pixel centres
        sampled = point_img[ij[keep, 1], ij[keep, 0]]
        lum = lambda c: c @ np.array([0.2126, 0.7152, 0.0722])  # noqa: E731
        ref = lum(sampled)
        point_rel = np.abs(lum(col[both][keep]) - ref) / max(float(ref.mean()), 1e-12)
        rows.append({
            "yaw": yaw, "raster_vs_path": by_part[""],
            "raster_shadows_vs_path": by_part["shadows"],
            "raster_bounce_vs_path": by_part["bounce"],
            "point_vs_raster_rel_mean": float(point_rel.mean()) if point_rel.size else None,
            "point_vs_raster_rel_p95": float(np.percentile(point_rel, 95))
            if point_rel.size else None,
            "wrongly_visible_share": float((backface & ~zbuf).sum() / max(backface.sum(), 1)),
            "wrongly_hidden_share": float((zbuf & ~backface).sum() / max(zbuf.sum(), 1)),
            "visible_vertices": int(zbuf.sum())})
        stem = f"faces_{tag}_yaw{int(yaw):02d}"
        error_map(out / f"{stem}_raster_vs_path", signed, mask, limit=0.3)
        scale = auto_expose(truth).max() / max(truth.max(), 1e-8)
        write_png(out / f"{stem}_path_raster.png", np.concatenate([truth, img], 1) * scale)
    return {"model": model.name, "tag": tag, "vertices": model.n_vertices, "size": size,
            "spp": spp,
            "light": getattr(envmap_file, "name", "sh"), "clamped_share": env.clamped_share,
            "rows": rows}


def _inside(uv: np.ndarray, camera: Camera) -> np.ndarray:
    return (uv[:, 0] >= 0) & (uv[:, 0] < camera.width) & (uv[:, 1] >= 0) & \
        (uv[:, 1] < camera.height)
