"""Files for `mi-face mesh-ae sample|interpolate`: meshes (PLY), pictures (PNG), JSON."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ...fileio import atomic_write_text
from ...model.face_model import FaceModel
from .render import grid, heat_colors, render_mesh
from .train import interpolate_part, load_trained, sample


def _ply(path: Path, V: np.ndarray, F: np.ndarray, colors=None) -> None:
    FaceModel.rigid("mesh", V, F).export_mesh(path, V, colors)


def write_samples(checkpoint, out, n: int = 8, seed: int = 0, size: int = 160,
                  columns: int = 8) -> dict:
    """sample_<i>.ply for n meshes decoded from the prior and samples.png, a grid of them."""
    out = Path(out)
    trained = load_trained(checkpoint)
    ds = trained.ds
    meshes = sample(trained, n, seed)
    for i, V in enumerate(meshes):
        _ply(out / f"sample_{i:03d}.ply", V, ds.triangles)
    png = out / "samples.png"
    from ...data.images import write_png

    write_png(png, grid([render_mesh(V, ds.triangles, size=size) for V in meshes],
                        min(columns, n)))
    return {"meshes": n, "picture": str(png)}


def write_interpolation(checkpoint, out, source: int = 0, target: int = 1, steps: int = 9,
                        part: int | None = None, size: int = 160) -> dict:
    """One row per part (LWAE; the whole code for the other models): the decoded sequence
    source -> target and the last frame coloured by its distance from the first (000 Fig. 18);
    PLY of every frame, interpolation.png, locality.json."""
    from ...data.images import write_png

    out = Path(out)
    trained = load_trained(checkpoint)
    F = trained.ds.triangles
    res = interpolate_part(trained, source, target, steps, part)
    frames = []
    for r, seq in enumerate(res["sequences"]):
        d = np.linalg.norm(seq[-1] - seq[0], axis=-1)
        for i, V in enumerate(seq):
            _ply(out / f"row{r}_frame{i:02d}.ply", V, F)
        frames += [render_mesh(V, F, size=size) for V in seq]
        frames.append(render_mesh(seq[-1], F, heat_colors(d), size=size))
    png = out / "interpolation.png"
    write_png(png, grid(frames, steps + 1))
    report = {"source": source, "target": target, "steps": steps, "parts": res["parts"],
              "picture": str(png)}
    atomic_write_text(out / "locality.json", json.dumps(report, indent=1))
    return report
