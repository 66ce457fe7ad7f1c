"""Why the correctives' final level fits its training images worse than its base level.

    python benchmarks/corrective_sampling.py RUN [RUN ...] [--images 40] [--tag NAME]
                                             [-o benchmarks/results]

RUN: a multi-level run folder of `benchmarks/correctives.py` (its `checkpoint.pt`), e.g.
`benchmarks/results/mofa/correctives_s1000/multilevel`. On as many of its training images
(`train_raster`, mi_face's own image formation) it compares the two ways of scoring a level:

- the point term the network was trained on (`losses.photometric` at every face vertex,
  l2,1, unweighted: what it lowers) and the raster image the evaluation scores (mean RGB
  distance over the true face mask, `metrics.photometric_error`);
- each part of the final level alone on the base level: the geometry correctives F_g (and
  their parts along and across the normal), the reflectance correctives F_r, the final light;
- how F_g's normal part lowers the point term: through the shading (the lanes' colours at
  the moved normals, sampled where the base lanes sample) or through where the moved lanes
  sample the image (the base colours at the moved projections), by the lanes' view cosine
  (camera visibility by ray casting, hidden lanes apart);
- where in the image F_g's normal part raises the raster error: the 3 px band inside the true
  face mask's outline, its interior, outside it.

Writes `benchmarks/results/corrective_sampling<TAG>.json` and prints a table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

COSINE_BINS = ((0.0, 0.2), (0.2, 0.5), (0.5, 1.01))
BAND_PX = 3


def normal_part(model, V, F_g, faces):
    """F_g's component along the normals of the shape V, on the face vertices."""
    n = model.vertex_normals(V)
    out = np.zeros_like(F_g)
    out[faces] = ((F_g * n).sum(1)[:, None] * n)[faces]
    return out


def analyse(run: Path, data: Path, n_images: int) -> dict:
    import torch
    from scipy import ndimage

    from mi_face.backend import dr, mi
    from mi_face.data.corpus import Corpus
    from mi_face.integrators.point import PointIntegrator
    from mi_face.integrators.render import render_fitted
    from mi_face.losses import bilinear, image_tensor, photometric
    from mi_face.metrics import photometric_error
    from mi_face.nets.decoder import CameraVisibility
    from mi_face.nets.train import load_encoder

    net, model, camera, _ = load_encoder(run / "checkpoint.pt")
    net.eval()
    lay, corpus = model.layout(), Corpus(data)
    integ, caster = PointIntegrator(model), CameraVisibility(model)
    faces = np.asarray(model.face_vertices)

    def render(x, F_g=None, F_r=None, occlusion=None):
        flat = lambda a: None if a is None else mi.Float(a.astype(np.float32).ravel())  # noqa: E731
        return integ.render(mi.TensorXf(np.asarray(x, np.float32)[None]), camera, faces[None],
                            vertex_offset=flat(F_g), albedo_offset=flat(F_r),
                            occlusion=occlusion)

    def point(x, target, F_g=None, F_r=None):
        return float(photometric(render(x, F_g, F_r), target, off_frame=True)[0])

    def lane_errors(sampler, shader, target):
        """Per lane ||I(u) - c|| with u from one render and c from another (one image)."""
        lane_image = dr.zeros(mi.UInt32, sampler.per_image)
        d = np.array(bilinear(target, sampler.uv, lane_image) - shader.color).T
        return np.sqrt((d ** 2).sum(1) + 1e-8)

    scores = {k: [] for k in ("point_base", "point_final", "point_F_g", "point_F_g_normal",
                              "point_F_g_tangent", "point_F_r", "point_light",
                              "raster_base", "raster_final", "raster_F_g", "raster_F_g_normal",
                              "raster_F_g_tangent", "raster_F_r", "raster_light")}
    paths = np.zeros(4)  # base, shading moved, sampling moved, both: summed lane errors
    n_lanes = 0
    bins = {k: np.zeros(3) for k in ["hidden"] + [f"{a:g}-{min(b, 1):g}" for a, b in COSINE_BINS]}
    regions = {k: np.zeros(3) for k in ("band", "interior", "outside")}
    for start in range(0, n_images, 8):
        b = corpus.get(list(range(start, min(n_images, start + 8))))
        with torch.no_grad():
            out = net(torch.from_numpy(b["images"]).permute(0, 3, 1, 2).contiguous())
        for j in range(len(b["images"])):
            xb, xf = out.base[j].double().numpy(), out.final(lay)[j].double().numpy()
            c = lay.split(xb)
            V, albedo = model.shape(c.alpha, c.delta), model.albedo(c.beta)
            F_g = out.vertex_offset[j].double().numpy().reshape(-1, 3)
            F_r = out.albedo_offset[j].double().numpy().reshape(-1, 3)
            F_n = normal_part(model, V, F_g, faces)
            img, mask = b["images"][j], b["masks"][j].astype(bool)
            target = image_tensor(img[None])
            for name, x, g, r in (("base", xb, None, None), ("final", xf, F_g, F_r),
                                  ("F_g", xb, F_g, None), ("F_g_normal", xb, F_n, None),
                                  ("F_g_tangent", xb, F_g - F_n, None), ("F_r", xb, None, F_r),
                                  ("light", xf, None, None)):
                scores[f"point_{name}"].append(point(x, target, g, r))
                scores[f"raster_{name}"].append(photometric_error(
                    model, camera, x, V if g is None else V + g, img, mask,
                    None if r is None else albedo + r))
            # Shading or sampling: the moved lanes' colours at the base lanes' pixels, and the
            # base colours at the moved lanes' pixels; lanes the camera sees at both.
            occ = caster(integ, camera, out.base[j:j + 1].float().contiguous(), faces[None])
            r0, r1 = render(xb), render(xb, F_n)
            seen = np.array(r0.front) & np.array(r1.front)
            shown = seen & np.array(render(xb, occlusion=occ).front)
            e = [lane_errors(s, t, target) for s, t in ((r0, r0), (r0, r1), (r1, r0), (r1, r1))]
            vis = np.array(r0.visible) & np.array(r1.visible) & shown
            paths += [x[vis].sum() for x in e]
            n_lanes += vis.sum()
            P, n = np.array(r0.position).T, np.array(r0.normal).T
            cos = -(P * n).sum(1) / np.linalg.norm(P, axis=1)
            for key, sel in [("hidden", seen & ~shown)] + [
                    (f"{a:g}-{min(bb, 1):g}", shown & (cos >= a) & (cos < bb))
                    for a, bb in COSINE_BINS]:
                bins[key] += [sel.sum(), e[0][sel].sum(), e[3][sel].sum()]
            # Where the raster error changes.
            e0 = np.linalg.norm(render_fitted(model, xb, V, camera, "raster") - img, axis=-1)
            e1 = np.linalg.norm(render_fitted(model, xb, V + F_n, camera, "raster") - img,
                                axis=-1)
            inner = ndimage.binary_erosion(mask, iterations=BAND_PX)
            for key, sel in (("band", mask & ~inner), ("interior", inner), ("outside", ~mask)):
                regions[key] += [sel.sum(), e0[sel].sum(), e1[sel].sum()]
    lanes = sum(v[0] for v in bins.values())
    return {"run": str(run), "images": n_images,
            "checkpoint_config": json.loads((run / "config.json").read_text()),
            **{k: float(np.mean(v)) for k, v in scores.items()},
            "point_paths": dict(zip(("base", "shading_moved", "sampling_moved", "both"),
                                    (float(v) for v in paths / max(n_lanes, 1)), strict=True)),
            "by_view_cosine": {k: {"lanes": float(v[0] / lanes), "base": float(v[1]),
                                   "F_g_normal": float(v[2])} for k, v in bins.items()},
            "raster_by_region": {k: {"pixels": int(v[0]), "base": float(v[1]),
                                     "F_g_normal": float(v[2])} for k, v in regions.items()}}


def table(result: dict) -> str:
    lines = ["| run | point term: base / final / base + normal F_g | raster error: base / "
             "final / base + normal F_g | raster error, base + one part alone: F_g / F_r / "
             "final light | normal F_g's point change: by shading / by sampling "
             "| its share at view cosine < 0.2 (lanes) | raster change in the 3 px outline "
             "band / interior / outside |", "|" + "---|" * 7]
    for r in result["runs"]:
        p = r["point_paths"]
        cos = r["by_view_cosine"]
        total = sum(v["F_g_normal"] - v["base"] for v in cos.values())
        graze = cos["0-0.2"]
        reg = r["raster_by_region"]
        change = {k: v["F_g_normal"] - v["base"] for k, v in reg.items()}
        mask_total = sum(reg[k]["base"] for k in ("band", "interior"))
        lines.append(" | ".join([
            f"| {r['label']}",
            f"{r['point_base']:.4f} / {r['point_final']:.4f} / {r['point_F_g_normal']:.4f}",
            f"{r['raster_base']:.4f} / {r['raster_final']:.4f} / {r['raster_F_g_normal']:.4f}",
            f"{r['raster_F_g']:.4f} / {r['raster_F_r']:.4f} / {r['raster_light']:.4f}",
            f"{p['shading_moved'] - p['base']:+.5f} / {p['sampling_moved'] - p['base']:+.5f}",
            f"{100 * (graze['F_g_normal'] - graze['base']) / total:.0f} % "
            f"({100 * graze['lanes']:.0f} %)",
            " / ".join(f"{100 * change[k] / mask_total:+.1f} %"
                       for k in ("band", "interior", "outside")) + " |"]))
    lines.append(f"\n{result['runs'][0]['images']} training images of each run; the raster "
                 "changes are of the error summed over the true face mask.")
    return "\n".join(lines)


def main() -> int:
    from mi_face.errors import ConfigError
    from mi_face.fileio import atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--labels", nargs="+", help="a name per run for the table")
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("--data", type=Path, default=Path("benchmarks/results/mofa/train_raster"))
    ap.add_argument("--tag", default="")
    ap.add_argument("-o", "--output", type=Path, default=Path("benchmarks/results"))
    args = ap.parse_args()
    labels = args.labels or [str(r) for r in args.runs]
    if len(labels) != len(args.runs):
        raise ConfigError("--labels needs one name per run")
    runs = []
    for run, label in zip(args.runs, labels, strict=True):
        if not (run / "checkpoint.pt").is_file():
            raise ConfigError(f"{run} has no checkpoint.pt (run benchmarks/correctives.py)")
        runs.append({"label": label, **analyse(run, args.data, args.images)})
    result = {"runs": runs}
    atomic_write_text(args.output / f"corrective_sampling{args.tag}.json",
                      json.dumps(result, indent=1))
    print(table(result))
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
