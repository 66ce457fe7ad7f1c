"""PIE on real photos: how well the embedding reproduces each portrait, and whether its edits
keep the person better than those of an embedding fitted to the pixels alone (thesis ch. 8.4,
Table 8.2's comparison with Image2StyleGAN).

    python benchmarks/pie.py [--rig CKPT] [--photos A.jpg ...] [--steps 200 100]

Per photo (default: ../shared/data/photos and multiview/hrn_one_person), two embeddings:
PIE (every term, z then z + residual) and the pixels alone (E_syn, directly in z + residual,
`PIEConfig(terms="synthesis", hierarchical=False)`). For each: PSNR against the photo in the
generator's 64 x 64 frame (sRGB), the 68-point error of dlib on the embedded face against the
photo's (NME over the landmark box's size), and dlib's face recognition distance between the
photo and the embedded face; then edits (yaw to -20 and +20 degrees, expression and light of
two corpus faces): the recognition distance of each edited face to the photo (dlib's same-person
threshold is 0.6) and how far the reader finds each edit's yaw from its target. Writes
results/pie.json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def default_photos() -> list[Path]:
    from mi_face.resources import shared_data_dir

    data = shared_data_dir()
    if data is None:
        return []
    return sorted([*(data / "photos").glob("*.jpg"), *(data / "photos").glob("*.ppm"),
                   *(data / "real" / "multiview" / "hrn_one_person").glob("*.jpg")])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rig", type=Path, default=RESULTS / "stylerig_rignet.pt")
    ap.add_argument("--photos", nargs="+", type=Path)
    ap.add_argument("--steps", type=int, nargs=2, default=[100, 50])
    ap.add_argument("-o", "--output", type=Path, default=RESULTS / "pie.json")
    args = ap.parse_args()
    photos = args.photos or default_photos()
    if not photos:
        print("no photos (the shared data is absent; pass --photos)")
        return 1

    import dataclasses

    import torch

    from mi_face.data.images import read_image_bounded
    from mi_face.detect import detector
    from mi_face.detect.recognition import FaceRecognizer, descriptor_distance
    from mi_face.nets.generator import DETECTION_UPSAMPLE, for_detection, to_linear
    from mi_face.nets.pie import MAX_PHOTO_PX, PIEConfig, PortraitTarget, embed
    from mi_face.nets.rig_edits import Edit, edit_latents, upsampled
    from mi_face.nets.stylerig import load_rig

    t0 = time.perf_counter()
    rig = load_rig(args.rig)
    det, rec = detector("dlib"), FaceRecognizer()
    pie = PIEConfig(latent_steps=args.steps[0], extended_steps=args.steps[1])
    methods = {"PIE": pie,
               "pixels alone": dataclasses.replace(pie, terms="synthesis", hierarchical=False)}
    lay = rig.reader.layout
    rot = lay.slices()["rotation"]
    rows = []
    for path in photos:
        image, _ = read_image_bounded(path, MAX_PHOTO_PX)
        faces = det.detect(image)
        if not faces:
            rows.append({"photo": path.name, "found": False})
            continue
        face = faces[0]
        photo_id = rec.descriptor(image, face)
        target = PortraitTarget.of(rig, image, face.landmarks, face.confidence)
        gen = rig.reader.view.framing
        target_lms = DETECTION_UPSAMPLE * gen.to_photo(
            target.landmarks[0].numpy().astype(np.float64))
        row = {"photo": path.name, "found": True}
        for name, cfg in methods.items():
            t = time.perf_counter()
            emb, history = embed(rig, target, rig.faces, cfg)
            with torch.no_grad():
                drawn = emb.images(rig)
            srgb = ((drawn[0] + 1) / 2).clamp(0, 1)
            goal = ((target.generated[0] + 1) / 2).clamp(0, 1)
            mse = float(((srgb - goal) ** 2).mean())
            big = for_detection(drawn)[0]
            m = {"psnr_db": 10 * np.log10(1 / max(mse, 1e-12)),
                 "seconds": time.perf_counter() - t,
                 "energy": history[-1]["energy"]}
            found = det.detect(big)
            if found:
                err = np.linalg.norm(found[0].landmarks - target_lms, axis=1).mean()
                m["landmark_nme"] = float(err / found[0].size)
                m["recognition"] = descriptor_distance(rec.descriptor(big, found[0]), photo_id)
            edits = [Edit.pose(yaw=-20), Edit.pose(yaw=20)]
            donors = rig.faces.codes[:2]
            result = edit_latents(rig, emb.z, edits, draw=lambda z, emb=emb: emb.images(rig, z))
            per_edit = {}
            for e in edits:
                read = result.readings[e.name][0]
                per_edit[e.name] = {"yaw_error_deg": float(abs(np.degrees(
                    read[rot.start + 1]) - e.values["yaw"]))}
            for k, donor in enumerate(donors):
                for component in ("expression", "light"):
                    tgt = result.codes.copy()
                    part = lay.slices()["delta" if component == "expression" else "gamma"]
                    tgt[:, part] = donor[part]
                    with torch.no_grad():
                        z = rig.edit(emb.z, torch.from_numpy(tgt).float(), component,
                                     torch.from_numpy(result.codes).float())
                        result.faces[f"{component}_{k}"] = to_linear(emb.images(rig, z))
                    per_edit[f"{component}_{k}"] = {}
            for key, entry in per_edit.items():
                face_img = result.faces[key][0]
                big = upsampled(face_img, DETECTION_UPSAMPLE)
                f = det.detect(big)
                entry["recognition"] = descriptor_distance(rec.descriptor(big, f[0]),
                                                           photo_id) if f else None
            m["edits"] = per_edit
            row[name] = m
        rows.append(row)
        print(f"  {path.name}: " + ", ".join(
            f"{n} {row[n]['psnr_db']:.1f} dB" for n in methods))
    result = {"photos": len(photos), "steps": args.steps, "rows": rows,
              "summary": summary(rows, list(methods)), "seconds": time.perf_counter() - t0}
    args.output.write_text(json.dumps(result, indent=1))
    print(table(result))
    print(f"wrote {args.output}")
    return 0


def summary(rows: list, methods: list) -> dict:
    out = {}
    for name in methods:
        ms = [r[name] for r in rows if r.get("found")]

        def mean(values):
            values = [v for v in values if v is not None]
            return float(np.mean(values)) if values else None

        edits = [e for m in ms for e in m["edits"].values()]
        out[name] = {
            "psnr_db": mean([m["psnr_db"] for m in ms]),
            "landmark_nme": mean([m.get("landmark_nme") for m in ms]),
            "recognition": mean([m.get("recognition") for m in ms]),
            "edit_recognition": mean([e["recognition"] for e in edits]),
            "edits_same_person": mean([float(e["recognition"] < 0.6) for e in edits
                                       if e["recognition"] is not None]),
            "edits_found": mean([float(e["recognition"] is not None) for e in edits]),
            "yaw_error_deg": mean([e["yaw_error_deg"] for e in edits if "yaw_error_deg" in e]),
            "seconds": mean([m["seconds"] for m in ms])}
    return out


def table(result: dict) -> str:
    found = sum(r.get("found", False) for r in result["rows"])
    lines = [f"{found} of {result['photos']} photos with a face; {result['steps'][0]} + "
             f"{result['steps'][1]} iterations", "",
             "| embedding | PSNR | landmark NME | recognition distance | edits: distance / "
             "same person / face found | yaw edits' error | seconds |",
             "|---|---|---|---|---|---|---|"]

    def f(v, fmt, scale=1.0):
        return "-" if v is None else format(scale * v, fmt)

    for name, s in result["summary"].items():
        lines.append(f"| {name} | {f(s['psnr_db'], '.1f')} dB | "
                     f"{f(s['landmark_nme'], '.1f', 100)} % | {f(s['recognition'], '.3f')} | "
                     f"{f(s['edit_recognition'], '.3f')} / "
                     f"{f(s['edits_same_person'], '.0f', 100)} % / "
                     f"{f(s['edits_found'], '.0f', 100)} % | {f(s['yaw_error_deg'], '.1f')} deg"
                     f" | {f(s['seconds'], '.0f')} |")
    return "\n".join(lines)


if __name__ == "__main__":
    from mi_face.cli import run_reporting_errors

    raise SystemExit(run_reporting_errors(main, Path(__file__).name))
