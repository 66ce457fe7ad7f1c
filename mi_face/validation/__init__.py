"""The validation study of the simplified image formation (`mi-face validate`).

Three studies (sphere, SH truncation, faces) measure, with numbers, error maps and plots, what
each assumption of MoFA's image formation costs against Mitsuba's path tracer. `run` writes
results.json, summary.md and the figures into one folder; `--quick` is the same study at small
sizes (under a minute) and is part of the test suite.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

from ..fileio import atomic_write_text
from ..resources import envmap_files, shared_data_dir
from .common import rounded

FULL = {"sphere": (256, 256), "sh": (128, 512, 4000), "faces": ((0, 15, 30, 45, 60), 240, 256)}
QUICK = {"sphere": (64, 32), "sh": (48, 32, 500), "faces": ((0, 60), 96, 24)}


def run(out_dir, quick: bool = False, progress=print) -> dict:
    from . import faces, sh_truncation, sphere
    from .summary import plots, summary_markdown

    cfg = QUICK if quick else FULL
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    data = shared_data_dir()
    envmaps = envmap_files()
    res: dict = {"quick": quick}

    progress("1/3 sphere under SH light: point, raster, path")
    res["sphere"] = sphere.run(out, *cfg["sphere"])
    progress(f"2/3 SH truncation on {len(envmaps)} HDR maps")
    res["sh_truncation"] = sh_truncation.run(out, envmaps[:1] if quick else envmaps,
                                             *cfg["sh"])
    from ..model.builtin import builtin_model

    models = [("builtin", builtin_model())]
    if data is not None and not quick:
        from ..errors import MiFaceError
        from ..model.importers import load_model

        try:
            models.append(("ict", load_model("ict")))
        except MiFaceError as e:
            progress(f"   (ICT skipped: {e})")
    studio = next((f for f in envmaps if f.name.startswith("studio")), None)
    res["faces"] = []
    for tag, model in models:
        progress(f"3/3 faces ({model.name}, {model.n_vertices} vertices), yaw "
                 f"{', '.join(map(str, cfg['faces'][0]))}")
        res["faces"].append(faces.run_model(model, out, *cfg["faces"], studio, tag))
    res["seconds"] = time.perf_counter() - t0
    res = rounded(res)
    res["plots"] = plots(res, out)
    atomic_write_text(out / "results.json", json.dumps(res, indent=1))
    atomic_write_text(out / "summary.md", summary_markdown(res))
    progress(f"wrote {out}/results.json, summary.md and figures in {res['seconds']:.1f} s")
    return res
