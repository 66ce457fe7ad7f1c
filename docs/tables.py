"""Regenerate every results table in docs/*.md and docs/notes/*.md from benchmarks/results/*.json.

    python docs/tables.py           # rewrite the tables in place
    python docs/tables.py --check   # exit 1 if a page's table differs from its JSON (CI)

A page marks a generated table with `<!-- table: NAME -->` ... `<!-- /table -->`; NAME is a
key of TABLES below, which says which JSON file(s) it reads and how it is laid out, so a
number in the docs cannot drift from the file it was measured into. Text outside the markers
is the page's own.
"""

from __future__ import annotations

import argparse
import difflib
import importlib.util
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
DOCS = ROOT / "docs"
MARKER = re.compile(r"(<!-- table: (?P<name>[\w.-]+) -->\n)(?P<body>.*?)(<!-- /table -->)",
                    re.S)


def load(name: str):
    return json.loads((RESULTS / name).read_text())


def benchmark(script: str):
    """A benchmarks/ script as a module (for its table function); its folder is on the path,
    as when it runs, for the helpers it imports from its neighbours."""
    if str(ROOT / "benchmarks") not in sys.path:
        sys.path.insert(0, str(ROOT / "benchmarks"))
    spec = importlib.util.spec_from_file_location(f"_bench_{script}",
                                                  ROOT / "benchmarks" / f"{script}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def script_table(script: str, name: str):
    """The registry entry of a table that a benchmarks/ script's `table` makes from one of
    its JSON files."""
    return lambda: benchmark(script).table(load(name))


def md(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


# -- real faces ----------------------------------------------------------------------------
def real_table(name: str):
    """A `mi-face bench real` run's tables."""
    def make() -> str:
        from mi_face.bench.real import table

        return table(load(name))
    return make


# The levers of Opt on real faces (benchmarks/results/real_levers/, docs/notes): file -> what
# Opt ran with, every other setting the default of the time (all parts).
REAL_LEVERS = {
    "ict_all.json": "all parts (the default until 2026-12-25)",
    "ict_it2.json": "all parts, --iterations 2",
    "ict_land10.json": "all parts, landmark weight x10",
    "ict_reg10.json": "all parts, identity prior x10",
    "ict_reg100.json": "all parts, identity prior x100",
    "ict_delta10.json": "all parts, expression prior x10",
    "ict_delta100.json": "all parts, expression prior x100",
    "ict_eapl.json": "--opt-parts expression,albedo,pose,light",
    "ict_idapl.json": "--opt-parts identity,albedo,pose,light",
    "ict_apl.json": "--opt-parts albedo,pose,light (today's default)",
}


def real_levers() -> str:
    def pct(v):
        return f"{100 * v:.2f} %"

    first = load("real_levers/ict_all.json")
    a, i = first["aflw2000"]["summary"], first["identity"]["summary"]["landmarks"]
    rows = [["mean face", pct(a["mean face"]["nme_3d"]), "-", "-", "-", "-", "-"],
            ["landmark stage", pct(a["landmarks"]["nme_3d"]),
             f"{a['landmarks']['worse_than_before']:.0%}", f"{i['ratio']:.3f}",
             f"{i['between_mm']:.2f}", pct(i["rank1"]), f"{i['between_to_population']:.2f}"]]
    for name, label in REAL_LEVERS.items():
        r = load(f"real_levers/{name}")
        a, i = r["aflw2000"]["summary"]["opt"], r["identity"]["summary"]["opt"]
        rows.append([f"Opt: {label}", pct(a["nme_3d"]), f"{a['worse_than_before']:.0%}",
                     f"{i['ratio']:.3f}", f"{i['between_mm']:.2f}", pct(i["rank1"]),
                     f"{i['between_to_population']:.2f}"])
    return md(["fit", "AFLW2000-3D 3D NME", "worse than the stage before", "identity "
               "within / between", "between (mm)", "rank-1", "between / population"], rows)


# -- fitting -------------------------------------------------------------------------------
def fit_table(name: str) -> str:
    from mi_face.bench.synthetic import table

    return table(load(name))


def opt_before_after() -> str:
    """Today's default Opt (visibility-aware shading, robust weights, skin-colour detail)
    against Opt before them, per benchmark: full-face and inner-face error, share of cases
    worse."""
    from mi_face.bench.synthetic import worse_shares

    def pair(stage: dict) -> str:
        inner = f"{stage['inner_mm']:.2f}" if "inner_mm" in stage else "-"
        return f"{stage['geometric_mm'][0]:.2f} / {inner}"

    rows = []
    for model in ("builtin", "ict"):
        for bg, tag in (("noise", ""), ("environment", "_envbg")):
            now = load(f"fit_{model}{tag}.json")
            # Before: Opt without visibility, robust weights and skin-colour detail.
            before = load(f"fit_{model}{tag}_vis-off_robust-off.json")
            for variant in ("exact", "noisy"):
                a, b = before["summary"][variant], now["summary"][variant]
                wa = worse_shares(before["rows"], variant, ["landmarks", "opt"])["opt"]
                wb = worse_shares(now["rows"], variant, ["landmarks", "opt"])["opt"]
                lm = b["landmarks"]
                removed = f"{100 * lm['removed_share']:.0f} -> " \
                    f"{100 * b['opt']['removed_share']:.0f} %"
                rows.append([now["model"], bg, variant, pair(lm), pair(a["opt"]),
                             pair(b["opt"]), removed, f"{100 * wa:.0f} % -> {100 * wb:.0f} %"])
    return md(["model", "background", "landmarks", "landmark stage (mm, full / inner)",
               "Opt before", "Opt now", "removed vs mean face (full)",
               "Opt worse than the landmark stage"], rows)


def fit_cell(result: dict, variant: str, stage: str, removed: bool = False) -> str:
    """One stage of a bench fit run: full / inner face (mm), optionally the share of the mean
    face's error removed, and after Opt the share of cases worse than the landmark stage."""
    from mi_face.bench.synthetic import worse_shares

    v = result["summary"][variant][stage]
    share = f", {100 * v['removed_share']:.0f} %" if removed else ""
    w = worse_shares(result["rows"], variant, ["landmarks", "opt"])[stage]
    worse = f", {100 * w:.0f} % worse" if stage == "opt" else ""
    return f"{v['geometric_mm'][0]:.2f} / {v['inner_mm']:.2f}{share}{worse}"


def opt_parts_default(tag: str) -> str:
    """A bench fit run with Opt's shape parts (all parts) against the same cases with today's
    default parts (albedo, pose, light): full / inner face (mm)."""
    runs = [load(f"fit_ict{tag}.json"), load(f"fit_ict{tag}_opt-albedo+pose+light.json")]
    rows = []
    for variant in runs[0]["summary"]:
        if variant not in runs[1]["summary"]:
            continue
        s = runs[0]["summary"][variant]
        rows.append([variant, f"{s['baseline_mm'][0]:.2f}", fit_cell(runs[0], variant,
                     "landmarks"), fit_cell(runs[0], variant, "opt"),
                     fit_cell(runs[1], variant, "opt")])
    return md(["landmarks", "mean face", "landmark stage", "Opt, all parts",
               "Opt, albedo + pose + light (default)"], rows)


def albedo_detail_choice() -> str:
    """Opt with 0, 24 and 64 skin-colour detail harmonics, on faces coloured by the model's
    albedo space and on faces with detail outside it (environment backgrounds)."""
    def run(model: str, tag: str, k: int) -> dict:
        if k == 24:  # today's default
            return load(f"fit_{model}_envbg{tag}.json")
        if k == 0 and not tag:  # the previous default, with Refine
            return load(f"fit_{model}_envbg_albedo-detail-0_stages-landmarks+opt+refine.json")
        return load(f"fit_{model}_envbg{tag}_albedo-detail-{k}.json")

    rows = []
    for model in ("builtin", "ict"):
        for appearance, tag in (("model's space", ""), ("with detail", "_detail")):
            runs = [run(model, tag, k) for k in ALBEDO_DETAIL_COUNTS]
            for variant in ("exact", "noisy"):
                rows.append([runs[0]["model"], appearance, variant,
                             fit_cell(runs[0], variant, "landmarks"),
                             *(fit_cell(r, variant, "opt") for r in runs)])
    return md(["model", "faces' albedo", "landmarks", "landmark stage (mm, full / inner)",
               *(f"Opt, K = {k}" for k in ALBEDO_DETAIL_COUNTS)], rows)


ALBEDO_DETAIL_COUNTS = (0, 24, 64)


def opt_foreshortening() -> str:
    """Opt with its photometric residuals weighed by view cosine (`--foreshortening on`)
    against the default, on both backgrounds: full / inner error and the share of cases
    where Opt ends worse than the landmark stage."""
    rows = []
    for model in ("builtin", "ict"):
        for bg, tag in (("noise", ""), ("environment", "_envbg")):
            now, weighted = load(f"fit_{model}{tag}.json"), \
                load(f"fit_{model}{tag}_foreshortening-on.json")
            for variant in ("exact", "noisy"):
                rows.append([now["model"], bg, variant,
                             *(fit_cell(r, variant, stage, removed=True) for r, stage in (
                                 (now, "landmarks"), (now, "opt"), (weighted, "opt")))])
    return md(["model", "background", "landmarks", "landmark stage (mm, full / inner, removed)",
               "Opt, default", "Opt, foreshortening on"], rows)


# Opt's full steps and samples side by side (one day's runs): the JSON's tag, the column's name.
OPT_ITERATIONS = (("_iterations-5", "5 steps (default)"), ("_iterations-10", "10 steps"),
                  ("_iterations-15", "15 steps"),
                  ("_iterations-10_samples-1000", "10 steps, 1000 vertices"),
                  ("_samples-0", "5 steps, all vertices"))


def opt_iterations() -> str:
    """Opt with more full steps or other vertex samples, against the default measured the same
    day, on both backgrounds: full / inner error, the mean face's share removed, cases worse
    than the landmark stage, and Opt's median time per image ("-" where not run)."""
    rows = []
    for model in ("builtin", "ict"):
        for bg, tag in (("noise", ""), ("environment", "_envbg")):
            names = [f"fit_{model}{tag}{t}.json" for t, _ in OPT_ITERATIONS]
            runs = [load(n) if (RESULTS / n).is_file() else None for n in names]
            for variant in ("exact", "noisy"):
                rows.append([runs[0]["model"], bg, variant,
                             fit_cell(runs[0], variant, "landmarks", removed=True),
                             *("-" if r is None else
                               f"{fit_cell(r, variant, 'opt', removed=True)}, "
                               f"{r['summary'][variant]['opt']['seconds']:.2f} s"
                               for r in runs)])
    return md(["model", "background", "landmarks", "landmark stage (mm, full / inner, removed)",
               *(name for _, name in OPT_ITERATIONS)], rows)


def issue25_targets() -> str:
    """Issue 25's accuracy targets against today's default pipeline (landmarks -> Opt) on
    both benchmarks: the points of the mean face's error Opt adds to the landmark stage (full
    face, inner face; asked >= 10), the full-face share removed, the cases Opt leaves worse
    than the landmark stage (asked <= 20 %) and Opt's median time per image."""
    from mi_face.bench.synthetic import worse_shares

    rows = []
    for model in ("builtin", "ict"):
        for bg, tag in (("noise", ""), ("environment", "_envbg")):
            run = load(f"fit_{model}{tag}.json")
            for variant in ("exact", "noisy"):
                lm, opt = (run["summary"][variant][k] for k in ("landmarks", "opt"))
                gain = 100 * (opt["removed_share"] - lm["removed_share"])
                inner = 100 * (opt["inner_removed_share"] - lm["inner_removed_share"])
                worse = worse_shares(run["rows"], variant, ["landmarks", "opt"])["opt"]
                rows.append([run["model"], bg, variant,
                             f"{100 * lm['removed_share']:.0f} -> "
                             f"{100 * opt['removed_share']:.0f} %",
                             f"{gain:+.1f} / {inner:+.1f}",
                             f"{100 * opt['inner_removed_share']:.0f} %",
                             f"{100 * worse:.0f} %", f"{opt['seconds']:.2f} s"])
    return md(["model", "background", "landmarks", "removed vs mean face (full)",
               "points gained by Opt (full / inner)", "inner face removed",
               "Opt worse than the landmark stage", "Opt time / image (median)"], rows)


def albedo_detail_effects() -> str:
    return benchmark("albedo_detail_effects").table(
        *(load(f"albedo_detail_effects_ict{tag}.json") for tag in ("", "_k24", "_k64")))


def opt_settings() -> str:
    d = load("opt_settings_ict.json")
    return md(["Opt setting", "mean face (mm)", "landmarks (mm)", "opt (mm)", "Opt time"],
              [[r["setting"], f"{r['mean face']:.2f}", f"{r['landmarks']:.2f}",
                f"{r['opt']:.2f}", f"{1e3 * r['opt_seconds']:.0f} ms"] for r in d["rows"]])


def opt_step() -> str:
    rows = load("opt_step.json")
    return md(["model", "samples", "J: rows x columns (geometric)", "linearise",
               "J^T J, J^T F", "energy", "Opt (2 + 5 steps)"],
              [[r["model"], r["samples"],
                f"{r['rows']} x {r['columns']} ({r['geometric_columns']})",
                f"{r['linearise_ms']:.1f} ms", f"{r['normal_equations_ms']:.1f} ms",
                f"{r['energy_ms']:.1f} ms", f"{r['opt_ms']:.0f} ms"] for r in rows])


def landmark_precision() -> str:
    d = load("landmark_precision_ict.json")
    fits = d["summary"]["fits"]
    sigmas = sorted({f["sigma_px"] for f in fits})
    noises = sorted({f["noise"] for f in fits})
    rows = []
    for n in noises:
        row = [f"{n} px ({next(f['noise_px'] for f in fits if f['noise'] == n):.2f})"]
        for s in sigmas:
            f = next(f for f in fits if f["noise"] == n and f["sigma_px"] == s)
            row.append(f"{f['geometric_mm']:.2f} / {f['identity_mm']:.2f} / "
                       f"{f['expression_mm']:.2f}, {100 * f['removed_share']:.0f} %")
        rows.append(row)
    return md(["landmark noise per coordinate (mean distance)",
               *[f"sigma_px {s}" for s in sigmas]], rows)


def detector_error_modes() -> str:
    """A dense detector's correlated error modelled in the landmark stage (measured, not
    kept: the code is in git, docs/notes/fitting-log.md)."""
    rows = []
    for model in ("ict", "builtin"):
        r = load(f"detector_error_modes_{model}.json")
        scales = sorted({x["scale"] for x in r["rows"]})
        for k in sorted({x["modes"] for x in r["rows"]}):
            by = {x["scale"]: x for x in r["rows"] if x["modes"] == k}
            best = min(by.values(), key=lambda x: x["geometric_mm"])
            rows.append([r["model"], k, f"{100 * by[scales[0]]['explained_held_out']:.0f} %",
                         *(f"{by[s]['geometric_mm']:.2f} mm" for s in scales),
                         f"{100 * (1 - best['geometric_mm'] / r['mean_face_mm']):.0f} % "
                         f"(x{best['scale']:g})"])
    return md(["model", "error modes K", "variance they explain on the held-out views",
               *(f"landmark stage, noise x{s:g}" for s in scales), "best: removed vs mean face"],
              rows)


def photo_speed(name: str = "photo_speed.json") -> str:
    return benchmark("photo_speed").table(load(name))


def detection(name: str = "detection.json") -> str:
    return benchmark("detection").table(load(name))


# -- image formation -----------------------------------------------------------------------
def image_formation() -> str:
    return benchmark("image_formation").table(load("image_formation.json"))


# -- MoFA ----------------------------------------------------------------------------------
# One line per run: what it tried. The numbers come from mofa_ict_<run>.json.
MOFA_RUNS = {
    "run_a": "self-supervised, thesis weights",
    "run_b": "+ the landmark surrogate loss",
    "run_c": "+ landmarks, w_reg 1e-3",
    "run_s500": "run_c with 500 sampled vertices",
    "run_sall": "run_c with all vertices",
    "run_d": "run_c for 4000 steps",
    "run_f": "run_c for 10000 steps",
    "run_g": "4 x 4 grid pooling, 120 px input",
    "run_h": "+ mirroring, cosine schedule",
    "run_j": "+ blendshape weights that can revive (inward clamp)",
    "run_k": "+ w_land 10",
    "run_l": "w_land 30 instead",
    "run_m": "run_k's flags on 3008 faces, 25000 steps",
    "run_n": "run_m, 8000 more steps",
    "run_r": "run_m fine-tuned on raster images of the same faces",
    "run_p": "run_m fine-tuned at w_photo 0.5",
    "run_q": "run_m fine-tuned at w_photo 0.15",
    "run_t": "run_m fine-tuned at w_photo 0.05",
    "run_u": "run_q + shifts (8 px) and colour gains (0.15)",
    "run_v": "run_u + 6016 raster images",
    "run_x": "run_q's weights and run_u's augmentation from scratch",
    "run_y": "run_x restarted from lr 1e-4",
    "run_z": "run_x, w_photo 1.92 for 8000 steps, then 0.15",
    "run_w": "run_y at 240 px input",
    "run_sx": "run_x + a supervised identity term (a reference, not MoFA)",
    "run_si": "run_y + a supervised identity term",
    "run_xz": "run_x with the depth learnt at the base rate",
    "run_yz": "run_xz restarted from lr 1e-4",
    "run_xz64k": "run_xz for 64000 steps",
    "run_xz96k": "run_xz64k restarted for 32000 steps from lr 1e-4",
    "run_xz128k": "run_xz96k restarted the same way (the committed encoder)",
    "run_xz160k": "run_xz128k restarted from lr 3e-4",
}


def _flags(d: dict) -> str:
    out = [f"{d['train_images']} faces", f"{d['steps']} steps"]
    if d.get("renderer") == "raster":
        out.append("raster")
    if d.get("landmarks"):
        out.append(f"w_land {d.get('land', 1.0):g}")
    out.append(f"w_reg {d['reg']:g}")
    if d.get("photo", 1.92) != 1.92:
        out.append(f"w_photo {d['photo']:g}")
    if d.get("weight_schedule"):
        out.append("staged " + ", ".join(f"{k} {v}" for k, v in d["weight_schedule"].items()))
    if d.get("mirror"):
        out.append("mirror")
    if d.get("lr_schedule") == "cosine":
        out.append("cosine")
    if d.get("lr", 3e-4) != 3e-4:
        out.append(f"lr {d['lr']:g}")
    if d.get("shift"):
        out.append(f"shift {d['shift']}, gain {d.get('gain', 0):g}")
    for part, m in (d.get("part_lr") or {}).items():
        out.append(f"{part} x{m:g}")
    if d.get("input_size") == 0:
        out.append("240 px input")
    if d.get("supervised_identity"):
        out.append(f"supervised identity {d['supervised_identity']:g}")
    if d.get("also"):
        out.append("+ " + ", ".join(Path(a).name for a in d["also"]))
    init = d.get("init") or ""
    if init:
        out.append("from " + (Path(init).parent.name if init.endswith("checkpoint.pt")
                              else Path(init).stem.replace("mofa_ict_encoder_", "")))
    return ", ".join(out)


def mofa_runs() -> str:
    rows, baseline = [], None
    for run, what in MOFA_RUNS.items():
        d = load(f"mofa_ict_{run}.json")
        a = d["after"]
        baseline = a["baseline_mm"]
        identity = f"{a['identity_mm']:.2f}" if "identity_mm" in a else "-"
        removed = 100 * (1 - a["geometric_mm"] / a["baseline_mm"])
        rows.append([run, what, _flags(d), f"{a['geometric_mm']:.2f}", f"{removed:.0f} %",
                     identity, f"{a['photometric']:.3f}", f"{a['landmark_px']:.2f}",
                     f"{d['training_seconds'] / 60:.0f} min"])
    return md(["run", "what it tried", "settings", "geometric (mm)", "removed", "identity (mm)",
               "photometric", "landmarks (px)", "training"], rows) + \
        f"\n\nMean face on these 80 held-out images: {baseline:.2f} mm."


def mofa_opt() -> str:
    d = load("mofa_opt_ict_run_xz128k.json")["summary"]
    rows = [["mean face (baseline)", f"{d['baseline_mm']:.2f}", "-",
             f"{d['baseline_identity_mm']:.2f}", f"{d['baseline_expression_mm']:.2f}", "-", "-",
             "-"]]
    for name, v in d.items():
        if not isinstance(v, dict):
            continue
        rows.append([name, f"{v['geometric_mm']:.2f}", f"{100 * v['removed_share']:.0f} %",
                     f"{v['identity_mm']:.2f}", f"{v['expression_mm']:.2f}",
                     f"{v['photometric']:.3f}", f"{v['landmark_px']:.1f}",
                     f"{1e3 * v['seconds']:.0f} ms"])
    return md(["start, method", "geometric (mm)", "removed vs mean face", "identity (mm)",
               "expression (mm)", "photometric", "landmarks (px)", "time / image"], rows)


def mofa_photometric() -> str:
    path, raster = load("mofa_photometric_ict.json"), load("mofa_photometric_ict_raster.json")
    cols = [(f"{r}", v) for r, v in path["runs"].items()] + \
        [(f"{r}, raster images", v) for r, v in raster["runs"].items()]
    keys = list(cols[0][1])
    return md(["code", *[c for c, _ in cols]],
              [[k.replace("true code", "the true code"), *[f"{v[k]:.3f}" for _, v in cols]]
               for k in keys])


def mofa_identity_steps() -> str:
    d = load("mofa_identity_ict_steps.json")
    runs = d["runs"]
    names = [Path(r).parent.name if r.endswith("checkpoint.pt")
             else Path(r).stem.replace("mofa_ict_encoder_", "") for r in runs]

    def span(v):
        return f"{min(v):.2f}-{max(v):.2f}"

    rows = [["identity modes 1-5: correlation", *[span(r["correlation"][1:6])
                                                  for r in runs.values()]],
            ["identity modes 1-5: slope", *[span(r["slope"][1:6]) for r in runs.values()]],
            ["modes 8 and up: mean correlation",
             *[f"{sum(r['correlation'][8:]) / len(r['correlation'][8:]):.2f}"
               for r in runs.values()]],
            ["identity error (mm), predicted identity scaled " +
             " / ".join(f"x {s}" for s in next(iter(runs.values()))["scaled_identity_mm"]),
             *[" / ".join(f"{v:.2f}" for v in r["scaled_identity_mm"].values())
               for r in runs.values()]],
            ["identity error (mm), true leading modes swapped in: " +
             " / ".join(f"0-{int(k) - 1}" for k in next(iter(runs.values()))[
                 "true_modes_identity_mm"]),
             *[" / ".join(f"{v:.2f}" for v in r["true_modes_identity_mm"].values())
               for r in runs.values()]]]
    return md(["", *names], rows)


def mofa_signal() -> str:
    rows = load("mofa_signal.json")
    out = []
    for r in rows:
        t = r["train"]
        out.append([r["trained on"], r["encoder"], r["steps"],
                    f"{r['held_out_before']:.4f} -> {r['held_out_after']:.4f}",
                    f"{sum(t[:30]) / len(t[:30]):.4f} -> {sum(t[-30:]) / len(t[-30:]):.4f}"])
    return md(["trained on", "encoder", "steps", "held-out landmark loss, before -> after",
               "training batches, first 30 -> last 30 steps"], out)


def camera_visibility(run: dict) -> str:
    """What a benchmarks/fml.py run's decoder masked: the lanes a ray from the camera finds
    hidden, or back faces alone."""
    return "ray cast" if run.get("visibility") else "back faces"


def fml_levers(files: list[str]) -> str:
    """FML's learned identity per run (one JSON of benchmarks/fml.py each): its settings
    against the thesis' (older runs, before `identity_features`, read the branch),
    single-frame and 4-frame identity and geometry."""
    out = []
    for name in files:
        r = load(name)
        rows = {x["name"].split(",")[1].strip(): x for x in r["rows"]
                if x["name"].startswith("FML")}
        one, many = rows["one frame"], rows[f"{r['frames']} frames"]
        rates = ", ".join(f"{k} x{v:g}" for k, v in r.get("fml_lr", {}).items()) or "-"
        out.append([r.get("identity_features", "branch"), r["people"],
                    f"{r.get('weights', {}).get('smooth', 1e-3):g}", rates,
                    camera_visibility(r),
                    "view cosine" if r.get("foreshortening") else "-", r["steps"],
                    f"{r['identity_baseline_mm']:.3f}", f"{one['identity_mm']:.3f}",
                    f"{many['identity_mm']:.3f}", f"{one['geometric_mm']:.3f}",
                    f"{many['geometric_mm']:.3f}", f"{many['photometric']:.3f}",
                    f"`{Path(name).stem}`"])
    return md(["identity read from", "people", "graph smoothness", "rate multipliers",
               "camera visibility", "lane weights", "steps",
               "mean identity (mm)", "identity, 1 frame (mm)", "identity, 4 frames (mm)",
               "geometric, 1 frame (mm)", "geometric, 4 frames (mm)", "photometric", "run"],
              out)


def fml_growth(files: list[str]) -> str:
    """How FML's learned identity grows with steps and people (one JSON of benchmarks/fml.py
    each): the 4-frame identity on the 10 validation people at each validation, and on the
    20 held-out people at the end with the paired per-person comparisons."""
    runs = {name: load(name) for name in files}
    steps = sorted({v["step"] for r in runs.values() for v in r["validation"]})
    out = []
    for name, r in runs.items():
        at = {v["step"]: v["identity_mm"] for v in r["validation"]}
        p = r["paired"]
        a, b = p["vs_mean_identity"], p["vs_one_frame"]
        many = next(x for x in r["rows"] if x["name"] == f"FML, {r['frames']} frames")
        out.append([r.get("identity_features", "branch"), r["people"],
                    camera_visibility(r), r["steps"],
                    *(f"{at[s]:.4f}" if s in at else "-" for s in steps),
                    f"{many['identity_mm']:.3f} / {r['identity_baseline_mm']:.3f}",
                    f"{a['better']} of {p['people']} (p = {a['p_value']:.2g})",
                    f"{b['better']} of {p['people']} (p = {b['p_value']:.2g})",
                    f"`{Path(name).stem}`"])
    baseline = runs[files[0]]["validation"][0]["identity_baseline_mm"]
    return md(["identity read from", "people", "camera visibility", "steps",
               *(f"validation, step {s} (mm)" for s in steps),
               "held out: 4 frames / mean identity (mm)", "people better than the mean identity",
               "people better than from one frame", "run"], out) + (
        f"\n\nValidation: 10 other people (40 images), whose mean identity is {baseline:.4f} mm; "
        "p: two-sided Wilcoxon signed-rank test of the 20 held-out people's paired "
        "differences.")


def mofa_throughput() -> str:
    d = load("mofa_throughput.json")
    return md(["vertices per image", "grid", "input (px)", "data (ms)", "encoder fwd+bwd (ms)",
               "decoder + loss fwd+bwd (ms)", "Adam (ms)", "step (ms)", "images / s"],
              [[r["samples"] if r["samples"] else f"all ({r['vertices']})", r["grid"],
                r["input_px"], f"{r['data_ms']:.1f}", f"{r['encoder_ms']:.1f}",
                f"{r['decoder_ms']:.1f}", f"{r['optimizer_ms']:.1f}", f"{r['step_ms']:.1f}",
                f"{r['images_per_s']:.1f}"] for r in d["rows"]])


# -- mesh autoencoders ---------------------------------------------------------------------
def mesh_ae(model: str) -> str:
    text = benchmark("mesh_autoencoders")._tables(load(f"mesh_ae_{model}.json"))
    return re.sub(r"^## ", "#### ", text, flags=re.M)  # headings below the page's own


def mesh_ae_fitting() -> str:
    return benchmark("mesh_ae_fitting").table(load("mesh_ae_fitting_builtin.json"))


TABLES = {
    "fit_builtin": lambda: fit_table("fit_builtin.json"),
    "fit_ict": lambda: fit_table("fit_ict.json"),
    "fit_builtin_raster": lambda: fit_table("fit_builtin_raster_vis-off_robust-off.json"),
    "fit_ict_raster": lambda: fit_table("fit_ict_raster_vis-off_robust-off.json"),
    "opt_settings": opt_settings,
    "opt_iterations": opt_iterations,
    "issue25_targets": issue25_targets,
    "opt_convergence": script_table("opt_convergence", "opt_convergence_ict.json"),
    "albedo_detail_choice": albedo_detail_choice,
    "albedo_detail_effects": albedo_detail_effects,
    "fit_builtin_envbg_detail": lambda: fit_table("fit_builtin_envbg_detail.json"),
    "fit_ict_envbg_detail": lambda: fit_table("fit_ict_envbg_detail.json"),
    "opt_before_after": opt_before_after,
    "opt_effects": script_table("opt_effects", "opt_effects_ict.json"),
    "framing": script_table("framing", "framing.json"),
    "framing_before": script_table("framing", "framing_before.json"),
    "framing_zoom": script_table("framing", "framing_zoom.json"),
    "framing_zoom_sigma": script_table("framing", "framing_zoom_sigma.json"),
    "opt_image_gap": script_table("opt_image_gap", "opt_image_gap_builtin.json"),
    "opt_effects_weights": script_table("opt_effects", "opt_effects_ict_weights.json"),
    "opt_visibility": lambda: benchmark("opt_step").visibility_table(
        load("opt_visibility.json")),
    "opt_occlusion": lambda: benchmark("opt_step").occlusion_table(load("opt_occlusion.json")),
    "focal": lambda: benchmark("focal").table(load("focal.json")["rows"]),
    "opt_step": opt_step,
    "landmark_precision": landmark_precision,
    "detection": detection,
    "detection_mediapipe": lambda: detection("detection_mediapipe.json"),
    "fit_builtin_mediapipe_envbg": lambda: fit_table("fit_builtin_mediapipe_envbg.json"),
    "fit_ict_mediapipe_envbg": lambda: fit_table("fit_ict_mediapipe_envbg.json"),
    "fit_ict_mediapipe_envbg_head-whole": lambda: fit_table(
        "fit_ict_mediapipe_envbg_head-whole.json"),
    "fit_ict_head-whole": lambda: fit_table("fit_ict_head-whole.json"),
    "fit_ict_envbg_detail_head-whole": lambda: fit_table(
        "fit_ict_envbg_detail_head-whole.json"),
    "fit_ict_dlib_envbg_head-whole": lambda: fit_table("fit_ict_dlib_envbg_head-whole.json"),
    "fit_ict_mediapipe_envbg_path": lambda: fit_table(
        "fit_ict_mediapipe_envbg_stages-landmarks+opt+path.json"),
    "photo_speed": photo_speed,
    "detector_error_modes": detector_error_modes,
    "photo_speed_mediapipe": lambda: photo_speed("photo_speed_mediapipe.json"),
    "fit_builtin_dlib": lambda: fit_table("fit_builtin_dlib_vis-off_robust-off.json"),
    "fit_builtin_envbg": lambda: fit_table("fit_builtin_envbg.json"),
    "fit_builtin_envbg_path": lambda: fit_table(
        "fit_builtin_envbg_stages-landmarks+opt+path.json"),
    "fit_ict_envbg_path": lambda: fit_table("fit_ict_envbg_stages-landmarks+opt+path.json"),
    "fit_ict_path": lambda: fit_table("fit_ict_stages-landmarks+opt+path.json"),
    "fit_builtin_path": lambda: fit_table("fit_builtin_stages-landmarks+opt+path.json"),
    "path_stage": lambda: benchmark("path_stage").table(load("path_stage_ict.json")["rows"]),
    "fit_ict_envbg": lambda: fit_table("fit_ict_envbg.json"),
    "opt_foreshortening": opt_foreshortening,
    "fit_builtin_opt_parts": lambda: fit_table(
        "fit_builtin_opt-albedo+pose+light_vis-off_robust-off.json"),
    "fit_ict_opt_parts": lambda: fit_table(
        "fit_ict_opt-albedo+pose+light_vis-off_robust-off.json"),
    "fit_ict_dlib": lambda: fit_table("fit_ict_dlib_vis-off_robust-off.json"),
    "image_formation": image_formation,
    "mofa_runs": mofa_runs,
    "mofa_opt": mofa_opt,
    "mofa_photometric": mofa_photometric,
    "mofa_identity_steps": mofa_identity_steps,
    "mofa_signal": mofa_signal,
    "mofa_throughput": mofa_throughput,
    "correctives": script_table("correctives", "correctives_ict.json"),
    "correctives_s1000": script_table("correctives", "correctives_ict_s1000.json"),
    "correctives_vis_s1000": script_table("correctives", "correctives_ict_vis_s1000.json"),
    "correctives_lr1_s1000": script_table("correctives", "correctives_ict_lr1_s1000.json"),
    "correctives_fs_s1000": script_table("correctives", "correctives_ict_fs_s1000.json"),
    "correctives_fs": script_table("correctives", "correctives_ict_fs.json"),
    "correctives_full_s3000": script_table("correctives", "correctives_ict_full_s3000.json"),
    "correctives_fs_train3000": script_table("correctives",
                                             "correctives_ict_fs_train3000.json"),
    "corrective_sampling": script_table("corrective_sampling", "corrective_sampling.json"),
    "fml": script_table("fml", "fml_ict.json"),
    "fml_s2000": script_table("fml", "fml_ict_s2000.json"),
    "fml_smooth": script_table("fml", "fml_ict_smooth1e-5.json"),
    "fml_smooth_s2000": script_table("fml", "fml_ict_smooth1e-5_s2000.json"),
    "fml_levers": lambda: fml_levers([
        "fml_ict.json", "fml_ict_smooth1e-5.json", "fml_ict_lr100.json",
        "fml_ict_vis_smooth1e-5.json", "fml_ict_vis_smooth1e-5_lr.json",
        "fml_ict_smooth1e-5_s2000.json", "fml_ict_vis_smooth1e-5_s2000.json",
        "fml_ict_vis_fs_smooth1e-5.json"]),
    "decoder_visibility": script_table("decoder_visibility", "decoder_visibility.json"),
    "fml_towers": lambda: fml_levers([
        "fml_ict_smooth1e-5.json", "fml_ict_towers_smooth1e-5.json",
        "fml_ict_towers_smooth1e-5_lr.json",
        "fml_ict_smooth1e-5_s6000.json", "fml_ict_towers_smooth1e-5_s6000.json",
        "fml_ict_towers_smooth1e-5_people800_s6000.json",
        "fml_ict_towers_smooth1e-5_people800_s12000.json",
        "fml_ict_towers_vis_smooth1e-5_people800_s6000.json"]),
    "fml_growth": lambda: fml_growth([
        "fml_ict_smooth1e-5_s6000.json", "fml_ict_towers_smooth1e-5_s6000.json",
        "fml_ict_towers_smooth1e-5_people800_s6000.json",
        "fml_ict_towers_smooth1e-5_people800_s12000.json",
        "fml_ict_towers_vis_smooth1e-5_people800_s6000.json"]),
    "fml_identity_signal": script_table("fml_identity_signal", "fml_identity_signal.json"),
    "mesh_ae_builtin": lambda: mesh_ae("builtin"),
    "mesh_ae_ict": lambda: mesh_ae("ict"),
    "mesh_ae_fitting": mesh_ae_fitting,
    "real_ict": real_table("real_ict.json"),
    "real_ict_init": real_table(
        "real_ict_aflw2000+identity_init-mofa_ict_encoder_run_xz128k.json"),
    "mofa_real": script_table("mofa_real", "mofa_real.json"),
    "generator_reading": script_table("generator_reading", "generator_reading.json"),
    "stylerig": script_table("stylerig", "stylerig.json"),
    "pie": script_table("pie", "pie.json"),
    "real_levers": real_levers,
    "video_mean": script_table("video", "video_ict_rounds0.json"),
    "video_joint": script_table("video", "video_ict_rounds2.json"),
    "video_init": script_table("video", "video_ict_init-mofa_ict_encoder_run_xz128k.json"),
    "video_command": script_table("video_command", "video_command.json"),
    "synthetic_opt_parts": lambda: opt_parts_default("_mediapipe_envbg_head-whole"),
}


def regenerate(text: str, page: str) -> str:
    def fill(m: re.Match) -> str:
        name = m.group("name")
        if name not in TABLES:
            raise SystemExit(f"{page}: unknown table {name!r}; known: {', '.join(TABLES)}")
        return f"{m.group(1)}{TABLES[name]().rstrip()}\n{m.group(4)}"

    return MARKER.sub(fill, text)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="change nothing; exit 1 on a stale "
                    "table")
    args = ap.parse_args(argv)
    stale = []
    for page in sorted([*DOCS.glob("*.md"), *DOCS.glob("notes/*.md")]):
        old = page.read_text()
        new = regenerate(old, str(page.relative_to(DOCS)))
        if new == old:
            continue
        if args.check:
            stale.append(page.name)
            sys.stdout.writelines(difflib.unified_diff(
                old.splitlines(True), new.splitlines(True), f"{page.name} (committed)",
                f"{page.name} (from the JSON)", n=1))
        else:
            page.write_text(new)
            print(f"updated {page.relative_to(ROOT)}")
    if stale:
        print(f"stale tables in {', '.join(stale)}: run python docs/tables.py", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
