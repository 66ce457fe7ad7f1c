"""The synthetic fitting benchmark (`mi-face bench fit`, benchmarks/fitting.py).

For each case of `data.synthetic.make_case` the pipeline is run from the mean face with exact and
with noisy (2 px) landmarks, and after each stage the fit is scored:

- geometric error (`metrics.geometric_error`), mean and std over the cases;
- photometric error (`metrics.photometric_error`) over the true face mask;
- landmark error (`metrics.landmark_error`) to the exact landmarks;
- time per image of each stage (the median over the cases: the first also compiles).
Every row comes with the do-nothing baseline: the mean face, neutral, under the same alignment.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..data.synthetic import make_case
from ..errors import MiFaceError
from ..fileio import atomic_write_text
from ..fitting import FitSettings, Fitter, Observation
from ..fitting.inputs import detected_observation
from ..fitting.problem import DETECTED_NOISE_PX
from ..metrics import geometric_error, inner_face_mask, landmark_error, photometric_error


def run(model, n_cases: int = 10, size: int = 240, spp: int = 256, envmaps=(), seed: int = 0,
        settings: FitSettings | None = None, progress=print, out: Path | None = None,
        renderer: str = "path", detector=None, background: str = "noise",
        appearance: str = "model", head=None) -> dict:
    """`renderer` "raster" renders the cases with mi_face's own image formation (the raster
    reference under the SH of the light) instead of path tracing: what Opt reaches without the
    model error of the SH-Lambertian simplification. With a `detector` each case is also
    fitted from the detector's 68 points (the face nearest the true landmarks; the landmark
    stage assuming DETECTED_NOISE_PX of noise), next to the detector's own landmark error;
    a dense detector's points too, with the model's dense correspondence, alone ("dense")
    and with the 68 ("dense+68"), next to their error against the projected correspondence.
    `background` "environment" puts the light's own map behind the face, `appearance`
    "detailed" gives the faces albedo detail outside the model's albedo space, `head`
    (`data.head.Head`) renders the whole head around the face: eyes, mouth interior, neck
    (`make_case`)."""
    settings = settings or FitSettings()
    camera = Camera.from_fov(size, size, 25)
    correspondence = None
    if detector is not None and getattr(detector, "dense", False):
        from ..detect.correspondence import load_correspondence

        correspondence = load_correspondence(model, detector.name)
    rng = np.random.default_rng(seed)
    fitter = Fitter(model, camera)
    rows = []
    for i in range(n_cases):
        t0 = time.perf_counter()
        case = make_case(model, camera, rng, envmaps, kind=renderer, spp=spp,
                         background_kind=background, appearance=appearance, head=head)
        render_s = time.perf_counter() - t0
        mean = model.mean_shape.astype(np.float64)
        inner = inner_face_mask(model, case.vertices)
        base = {"geometric_mm": geometric_error(model, mean, case.vertices),
                "inner_mm": geometric_error(model, mean, case.vertices, inner)}
        variants = [("exact", case.landmarks, case.confidence, settings),
                    ("noisy", case.noisy_landmarks, case.confidence, settings)]
        detected_px = dense_px = None
        if detector is not None:
            used = case.confidence > 0
            faces = detector.detect(case.image)
            if faces:
                f = min(faces, key=lambda f: np.linalg.norm(
                    f.landmarks[used] - case.landmarks[used], axis=1).mean())
                detected_px = float(np.linalg.norm(f.landmarks[used] - case.landmarks[used],
                                                   axis=1).mean())
                noisy = dataclasses.replace(settings, sigma_px=DETECTED_NOISE_PX)
                variants.append(("detected", f.landmarks, f.confidence, noisy))
                if correspondence is not None and f.dense is not None:
                    # as `mi-face fit` observes it: the dense points instead of the 68
                    seen = detected_observation(Observation(case.image), f, correspondence)
                    dense_px = correspondence.error_px(f.dense, camera, case.vertices,
                                                       case.code)
                    variants.append(("dense", seen.landmarks, seen.confidence, noisy,
                                     seen.dense))
                    variants.append(("dense+68", f.landmarks, f.confidence, noisy, seen.dense))
        for variant, pts, conf, how, *dense in variants:
            try:
                r = fitter.fit([Observation(case.image, pts, conf.copy(),
                                            dense=dense[0] if dense else None)], how,
                               progress=lambda m: None)
            except MiFaceError as e:  # counted, not hidden: the pipeline refused the case
                rows.append({"case": i, "landmarks": variant, "refused": str(e),
                             "baseline": base})
                continue
            scores = {}
            for name, (X, Vs, albedos) in r.snapshots.items():
                x, V = X[0], Vs[0]
                scores[name] = {
                    "geometric_mm": geometric_error(model, V, case.vertices),
                    "inner_mm": geometric_error(model, V, case.vertices, inner),
                    "photometric": photometric_error(model, camera, x, V, case.image,
                                                     case.mask, albedos[0]),
                    "landmark_px": landmark_error(model, camera, x, V, case.landmarks,
                                                  case.confidence),
                    "seconds": sum(e["seconds"] for e in r.log if e["stage"] == name)}
            rows.append({"case": i, "landmarks": variant, "light": case.light,
                         "yaw": float(np.degrees(case.code.rotation[1])), "baseline": base,
                         "stages": scores, "render_seconds": render_s,
                         "detector_error_px": detected_px if variant != "exact" and
                         variant != "noisy" else None,
                         "dense_error_px": dense_px if variant.startswith("dense") else None})
        last = rows[-1].get("stages", {})
        progress(f"  case {i + 1}/{n_cases} ({case.light}, yaw "
                 f"{np.degrees(case.code.rotation[1]):+.0f}): baseline "
                 f"{base['geometric_mm']:.2f} mm -> " + ", ".join(
                     f"{k} {v['geometric_mm']:.2f} mm" for k, v in last.items()) +
                 f" ({rows[-1]['landmarks']})")
    summary = summarise(rows, settings.stages)
    result = {"model": model.name, "vertices": model.n_vertices, "cases": n_cases,
              "size": size, "renderer": renderer, "spp": spp,
              "lights": sorted({r["light"] for r in rows}),
              "detector": None if detector is None else detector.name,
              "background": background, "appearance": appearance,
              "head": "face" if head is None else "whole",
              "settings": dataclasses.asdict(settings),
              "summary": summary, "rows": rows}
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(result, indent=1))
    return result


def summarise(rows: list, stages) -> dict:
    out = {}
    for variant in dict.fromkeys(r["landmarks"] for r in rows):
        sel = [r for r in rows if r["landmarks"] == variant and "stages" in r]
        refused = sum(1 for r in rows if r["landmarks"] == variant and "refused" in r)
        if not sel:
            out[variant] = {"refused": refused}
            continue
        base = np.array([r["baseline"]["geometric_mm"] for r in sel])
        out[variant] = {"baseline_mm": [float(base.mean()), float(base.std())],
                        "refused": refused}
        has_inner = "inner_mm" in sel[0]["baseline"]
        if has_inner:
            base_in = np.array([r["baseline"]["inner_mm"] for r in sel])
            out[variant]["baseline_inner_mm"] = float(base_in.mean())
        det = [r["detector_error_px"] for r in sel if r.get("detector_error_px") is not None]
        if det:
            out[variant]["detector_error_px"] = float(np.mean(det))
        dense = [r["dense_error_px"] for r in sel if r.get("dense_error_px") is not None]
        if dense:
            out[variant]["dense_error_px"] = float(np.mean(dense))
        for st in stages:
            g = np.array([r["stages"][st]["geometric_mm"] for r in sel])
            out[variant][st] = {
                "geometric_mm": [float(g.mean()), float(g.std())],
                "removed_share": float(1 - g.mean() / base.mean()),
                "photometric": float(np.mean([r["stages"][st]["photometric"] for r in sel])),
                "landmark_px": float(np.mean([r["stages"][st]["landmark_px"] for r in sel])),
                # The median: the first image of a run also pays for compiling the kernels.
                "seconds": float(np.median([r["stages"][st]["seconds"] for r in sel]))}
            if has_inner:
                gi = np.array([r["stages"][st]["inner_mm"] for r in sel])
                out[variant][st]["inner_mm"] = float(gi.mean())
                out[variant][st]["inner_removed_share"] = float(1 - gi.mean() / base_in.mean())
    return out


def worse_shares(rows: list, variant: str, stages) -> dict:
    """Per stage, the share of the cases where it left the shape (full face area) worse than
    the stage before it (the landmark stage: than the mean face)."""
    sel = [r for r in rows if r["landmarks"] == variant and "stages" in r]
    out, before = {}, None
    for st in stages:
        if not sel or st not in sel[0]["stages"]:
            continue
        prev = [r["baseline"]["geometric_mm"] if before is None else
                r["stages"][before]["geometric_mm"] for r in sel]
        out[st] = float(np.mean([r["stages"][st]["geometric_mm"] > p
                                 for r, p in zip(sel, prev, strict=True)]))
        before = st
    return out


def table(result: dict) -> str:
    how = f"path traced at {result['spp']} spp" if result["renderer"] == "path" \
        else "rendered by the raster reference"
    if result.get("background") == "environment":
        how += ", the environment map behind the face"
    if result.get("appearance") == "detailed":
        how += ", albedo detail outside the model's space"
    if result.get("head") == "whole":
        how += ", the whole head (eyes, mouth interior, neck)"
    lines = [f"{result['model']} ({result['vertices']} vertices), {result['cases']} cases, "
             f"{result['size']}x{result['size']} px {how}", "",
             "| landmarks | stage | geometric (mm) | removed vs mean face | worse than the stage "
             "before | inner face (mm) | removed | photometric | landmarks (px) | time / image "
             "(median) |", "|---|---|---|---|---|---|---|---|---|---|"]
    for variant, s in result["summary"].items():
        label = variant
        if "detector_error_px" in s:
            label = f"{variant} ({result.get('detector')}, {s['detector_error_px']:.1f} px off" + \
                (f", dense {s['dense_error_px']:.1f} px" if "dense_error_px" in s else "") + ")"
        if s.get("refused"):
            label += f", {s['refused']} refused"
        if "baseline_mm" not in s:
            lines.append(f"| {label} | every case refused | - | - | - | - | - | - | - | - |")
            continue
        worse = worse_shares(result.get("rows", []), variant, result["settings"]["stages"])
        b = s["baseline_mm"]
        bi = f"{s['baseline_inner_mm']:.2f}" if "baseline_inner_mm" in s else "-"
        lines.append(f"| {label} | mean face (baseline) | {b[0]:.2f} +- {b[1]:.2f} | - | - | "
                     f"{bi} | - | - | - | - |")
        for st, v in s.items():
            if not isinstance(v, dict):
                continue
            g = v["geometric_mm"]
            inner = (f"{v['inner_mm']:.2f} | {100 * v['inner_removed_share']:.0f} %"
                     if "inner_mm" in v else "- | -")
            w = f"{100 * worse[st]:.0f} %" if st in worse else "-"
            lines.append(f"| {label} | {st} | {g[0]:.2f} +- {g[1]:.2f} | "
                         f"{100 * v['removed_share']:.0f} % | {w} | {inner} | "
                         f"{v['photometric']:.4f} | {v['landmark_px']:.2f} | "
                         f"{1e3 * v['seconds']:.0f} ms |")
    return "\n".join(lines)
