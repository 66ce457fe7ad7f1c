"""What the training decoders see at the true codes: lanes hidden behind the face.

    python benchmarks/decoder_visibility.py [--data benchmarks/results/mofa/val_raster_frames4]
                                            [--images 40]

The corpus images are mi_face's own image formation (`--renderer raster`), so at the true code
every lane's photometric residual would be near zero if the decoder saw what the camera sees.
The point integrator culls back faces only: a front-facing vertex behind the nose, the brow or
a lip samples the pixel of the surface in front of it. For each image this measures, at the
true code and every face vertex, the share of the culled-visible lanes that a ray from the
camera centre finds hidden (`nets.decoder.CameraVisibility`), their share of the squared
photometric residual (FML's term) and of its l2,1 form (MoFA's), and the mean squared
residual with and without the mask; and, of the lanes left, the share of the squared
residual at grazing angles (the cosine between normal and view ray below 0.2: the silhouette,
where a lane's bilinear sample mixes in the background). Any corpus works (`mi-face corpus`);
the default is the one `benchmarks/fml.py` makes. Writes
benchmarks/results/decoder_visibility.json and prints the table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

GRAZING = 0.2  # cosine between the normal and the ray to the camera


def per_image(integ, visibility, camera, batch: dict) -> list[dict]:
    """The measurements of each image of a corpus batch at its true codes (`integ` the point
    integrator of the corpus' model, `visibility` its `nets.decoder.CameraVisibility`)."""
    import torch

    from mi_face.backend import dr, mi
    from mi_face.losses import image_tensor, photometric_residuals

    model = integ.model
    codes = batch["codes"].astype(np.float32)
    B = len(codes)
    ids = np.broadcast_to(np.asarray(model.face_vertices), (B, len(model.face_vertices)))
    r = integ.render(mi.TensorXf(codes), camera, ids)
    residual = np.array(dr.norm(photometric_residuals(r, image_tensor(batch["images"]))))
    seen = visibility(integ, camera, torch.from_numpy(codes), ids)
    culled = np.array(r.visible).reshape(B, -1)
    P = np.array(r.position).T.reshape(B, -1, 3)
    n = np.array(r.normal).T.reshape(B, -1, 3)
    cos = -(n * P).sum(-1) / np.linalg.norm(P, axis=-1)
    residual = residual.reshape(B, -1)
    layout = model.layout()
    out = []
    for b in range(B):
        v = culled[b]
        hidden = v & ~seen.camera_visible[b][ids[b]]
        kept = v & ~hidden
        sq = residual[b] ** 2
        out.append({
            "yaw_deg": float(np.degrees(layout.split(codes[b]).rotation[1])),
            "hidden_share": float(hidden.sum() / max(v.sum(), 1)),
            "hidden_sq_share": float(sq[hidden].sum() / max(sq[v].sum(), 1e-12)),
            "hidden_l21_share": float(residual[b][hidden].sum() /
                                      max(residual[b][v].sum(), 1e-12)),
            "mean_sq_culled": float(sq[v].mean()),
            "mean_sq_visible": float(sq[kept].mean()),
            "grazing_share": float((kept & (cos[b] < GRAZING)).sum() / max(kept.sum(), 1)),
            "grazing_sq_share": float(sq[kept & (cos[b] < GRAZING)].sum() /
                                      max(sq[kept].sum(), 1e-12))})
    return out


def table(result: dict) -> str:
    rows = result["images"]
    yaw = np.abs([r["yaw_deg"] for r in rows])
    lines = ["| images | lanes hidden behind the face | their share of the squared residual | "
             "of the l2,1 residual | mean squared residual, culled only | with camera "
             "visibility | grazing lanes left (cos < 0.2) | their share of the squared "
             "residual |", "|" + "---|" * 8]
    for name, m in (("all", np.ones(len(rows), bool)), ("yaw under 20 deg", yaw < 20),
                    ("yaw 20 deg or more", yaw >= 20)):
        if not m.any():
            continue
        sel = [r for r, k in zip(rows, m, strict=True) if k]

        def mean(key, sel=sel):
            return float(np.mean([r[key] for r in sel]))

        lines.append(f"| {name} ({len(sel)}) | {100 * mean('hidden_share'):.0f} % | "
                     f"{100 * mean('hidden_sq_share'):.0f} % | "
                     f"{100 * mean('hidden_l21_share'):.0f} % | {mean('mean_sq_culled'):.4f} | "
                     f"{mean('mean_sq_visible'):.4f} | {100 * mean('grazing_share'):.0f} % | "
                     f"{100 * mean('grazing_sq_share'):.0f} % |")
    return "\n".join(lines) + (f"\n\n{result['model']} at the true codes of {len(rows)} images "
                               f"of `{result['data']}` ({result['renderer']}), every face "
                               "vertex.")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path,
                    default=Path("benchmarks/results/mofa/val_raster_frames4"))
    ap.add_argument("--images", type=int, default=40)
    ap.add_argument("-o", "--output", type=Path,
                    default=Path("benchmarks/results/decoder_visibility.json"))
    args = ap.parse_args()

    from mi_face.camera import Camera
    from mi_face.data.corpus import Corpus
    from mi_face.fileio import atomic_write_text
    from mi_face.integrators.point import PointIntegrator
    from mi_face.model.importers import load_model
    from mi_face.nets.decoder import CameraVisibility

    corpus = Corpus(args.data)
    m = corpus.manifest
    model = load_model(m["model"])
    camera = Camera.from_fov(m["size"], m["size"], m["fov_y_deg"])
    integ, visibility = PointIntegrator(model), CameraVisibility(model)
    n = min(args.images, len(corpus))
    rows = []
    for start in range(0, n, 8):
        rows += per_image(integ, visibility, camera,
                          corpus.get(list(range(start, min(start + 8, n)))))
    result = {"data": str(args.data), "model": corpus.manifest["model"],
              "renderer": corpus.manifest.get("renderer", "path"), "images": rows}
    atomic_write_text(args.output, json.dumps(result, indent=1))
    print(table(result) + f"\n\nwrote {args.output}")
    return 0


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
