"""Tables (markdown) and plots of a validation result."""

from __future__ import annotations

from pathlib import Path

from .faces import PARTS
from .report import line_plot


def _pct(v, digits: int = 1) -> str:
    return "-" if v is None else f"{100 * v:.{digits}f} %"


def _stats_cells(st: dict) -> str:
    return " | ".join(_pct(st[k]) for k in ("signed", "rms", "rms_denoised", "noise"))


def plots(res: dict, out: Path) -> list[str]:
    files = []
    for f in res["faces"]:
        yaws = [r["yaw"] for r in f["rows"]]
        series = {k: [100 * (r["raster_vs_path"].get(k, {}).get("rms_denoised") or float("nan"))
                      for r in f["rows"]] for k in ("face", *PARTS)}
        name = f"faces_{f['tag']}_error_vs_yaw.png"
        line_plot(out / name, yaws, series, "yaw (degrees)",
                  "RMS relative error, noise removed (%)",
                  f"{f['model']}: cost of ignoring shadows and interreflection")
        files.append(name)
        name = f"faces_{f['tag']}_visibility_vs_yaw.png"
        line_plot(out / name, yaws, {
            "wrongly visible (backface test)": [100 * r["wrongly_visible_share"]
                                                for r in f["rows"]],
            "wrongly hidden": [100 * r["wrongly_hidden_share"] for r in f["rows"]]},
            "yaw (degrees)", "share of vertices (%)",
            f"{f['model']}: backface culling vs z-buffer")
        files.append(name)
    return files


def summary_markdown(res: dict) -> str:
    s = res["sphere"]
    lines = ["# Validation results" + (" (quick)" if res["quick"] else ""), "",
             "## 1. Sphere under SH light", "",
             f"{s['size']}x{s['size']} px, path tracer at {s['spp']} spp (two seeds).", "",
             "| channel | raster / path | 1-sigma noise of the mean | deviation in sigmas |",
             "|---|---|---|---|"]
    for c, name in enumerate("RGB"):
        lines.append(f"| {name} | {s['raster_over_path'][c]:.4f} | "
                     f"{_pct(s['mc_noise_of_mean'][c], 3)} | "
                     f"{s['ratio_in_noise_sigmas'][c]:+.1f} |")
    lines += ["", f"Point integrator vs the closed form rho E(n)/pi at its vertices: max "
              f"relative error {s['point_vs_closed_form_max_rel']:.1e}.", "",
              "## 2. SH truncation of real HDR maps", "",
              "Irradiance E over 3-band SH vs exact quadrature of the map over all normals "
              "(relative per normal, and relative to the mean irradiance); then a "
              "path-traced sphere under the full map vs `sh_lambertian`: signed mean and "
              "RMS of the luminance error relative to the mean, the RMS with the Monte Carlo "
              "noise removed, and that noise.", "",
              "| map | E: mean rel. error | p95 | max | mean / mean E | max / mean E | "
              "E < 0 | sphere: signed | RMS | RMS without noise | path noise |",
              "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in res["sh_truncation"]:
        lines.append(f"| {m['map']} | {_pct(m['quadrature_rel_error_mean'])} | "
                     f"{_pct(m['quadrature_rel_error_p95'])} | "
                     f"{_pct(m['quadrature_rel_error_max'])} | "
                     f"{_pct(m['quadrature_error_over_mean_E'])} | "
                     f"{_pct(m['quadrature_error_over_mean_E_max'])} | "
                     f"{_pct(m['negative_irradiance_share'])} | "
                     + _stats_cells(m["sphere_vs_path"]) + " |")
    for f in res["faces"]:
        lines += ["", f"## 3. Faces: {f['model']} ({f['vertices']} vertices), "
                  f"{f['size']}x{f['size']} px, path at {f['spp']} spp, max depth 8", "",
                  "Raster vs path under the same light, luminance error relative to the "
                  "region's mean: signed mean (positive: the raster is brighter, i.e. the "
                  "path tracer shows shadow) / RMS with the Monte Carlo noise removed; last "
                  "column the path tracer's noise per pixel.", "",
                  "| yaw | face | " + " | ".join(PARTS) + " | path noise |",
                  "|---|---|" + "---|" * len(PARTS) + "---|"]
        for r in f["rows"]:
            cells = []
            for k in ("face", *PARTS):
                v = r["raster_vs_path"].get(k)
                cells.append("-" if v is None or v["signed"] is None else
                             f"{_pct(v['signed'], 1)} / {_pct(v['rms_denoised'])}")
            noise = r["raster_vs_path"].get("face", {}).get("noise")
            lines.append(f"| {r['yaw']} | " + " | ".join(cells) + f" | {_pct(noise)} |")
        lines += ["", "The same with the visibility transfer in the raster (Opt's "
                  "`--visibility`): the face's own shadows / shadows and one bounce of "
                  "interreflection, RMS with the Monte Carlo noise removed (the signed mean in "
                  "brackets).", "",
                  "| yaw | " + " | ".join(("face", *PARTS)) + " |",
                  "|---|" + "---|" * (len(PARTS) + 1)]
        for r in f["rows"]:
            cells = []
            for k in ("face", *PARTS):
                s, b = (r.get(f"raster_{kind}_vs_path", {}).get(k) for kind in
                        ("shadows", "bounce"))
                cells.append("-" if s is None or b is None or s["signed"] is None else
                             f"{_pct(s['rms_denoised'])} ({_pct(s['signed'], 1)}) / "
                             f"{_pct(b['rms_denoised'])} ({_pct(b['signed'], 1)})")
            lines.append(f"| {r['yaw']} | " + " | ".join(cells) + " |")
        lines += ["", "| yaw | point vs raster at vertices: mean | p95 | wrongly visible "
                  "(backface) | wrongly hidden | z-buffer-visible vertices |",
                  "|---|---|---|---|---|---|"]
        for r in f["rows"]:
            lines.append(f"| {r['yaw']} | {_pct(r['point_vs_raster_rel_mean'])} | "
                         f"{_pct(r['point_vs_raster_rel_p95'])} | "
                         f"{_pct(r['wrongly_visible_share'], 2)} | "
                         f"{_pct(r['wrongly_hidden_share'], 2)} | {r['visible_vertices']} |")
    lines += ["", f"Total time: {res['seconds']:.0f} s.", ""]
    return "\n".join(lines)
