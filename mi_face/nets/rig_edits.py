"""Edits of generated faces and embedded portraits through a RigNet (`mi-face edit`'s API).

    edits = [Edit.pose(yaw=20), Edit.expression({"jawOpen": 0.8}, model), Edit.light(45, 20)]
    result = edit_latents(rig, z, edits)          # sources, edited faces, their readings
    write_edits(out, rig, result)                 # PNGs, reconstructions, contact sheet, JSON

An edit sets one component of each source's reading (`Edit.target`), its RigNet maps the source
latent to one that the generator draws with it, and the reader reads the result back: the
readings (target and reached) go to edits.json. Pose angles are the face model's (degrees,
yaw about the model's up axis, pitch about its left-right axis); a light direction is given
by azimuth (0: from the camera, positive: from the face's left, the viewer's right) and
elevation (positive: from above) in the model's frame (x right, y up, z towards the camera,
docs/conventions.md): the source's first band and the strength of its second are kept and
turned to that direction, its third band dropped.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import ConfigError
from .stylerig import Rig


@dataclass(frozen=True)
class Edit:
    """One edit: its `name` (a file name part), the `component` it sets and the numbers."""

    name: str
    component: str
    values: dict = field(default_factory=dict)

    @classmethod
    def pose(cls, yaw: float | None = None, pitch: float | None = None) -> Edit:
        if yaw is None and pitch is None:
            raise ConfigError("a pose edit needs a yaw or a pitch")
        name = "pose" + (f"_yaw{yaw:+g}" if yaw is not None else "") + \
            (f"_pitch{pitch:+g}" if pitch is not None else "")
        return cls(name, "pose", {"yaw": yaw, "pitch": pitch})

    @classmethod
    def expression(cls, weights: dict, model) -> Edit:
        names = list(model.exp_names or ())
        for k, w in weights.items():
            if k not in names:
                raise ConfigError(f"unknown expression {k!r}; the model's are: "
                                  f"{', '.join(names) or 'unnamed (PCA)'}")
            if not np.isfinite(w):
                raise ConfigError(f"expression {k}: the weight must be a number")
        return cls("expression_" + "_".join(f"{k}{w:+g}" for k, w in weights.items()),
                   "expression", dict(weights))

    @classmethod
    def light(cls, azimuth: float, elevation: float) -> Edit:
        if not (np.isfinite(azimuth) and np.isfinite(elevation)) or abs(elevation) > 90:
            raise ConfigError("a light direction needs an azimuth and an elevation within "
                              "+-90 degrees")
        return cls(f"light_az{azimuth:+g}_el{elevation:+g}", "light",
                   {"azimuth": azimuth, "elevation": elevation})

    def target(self, model, codes: np.ndarray) -> np.ndarray:
        """The source codes (B, size) with this edit's component set."""
        lay = model.layout()
        s = lay.slices()
        out = np.array(codes, dtype=np.float64, copy=True)
        if self.component == "pose":
            rot = s["rotation"]
            if self.values["pitch"] is not None:
                out[:, rot.start] = np.radians(self.values["pitch"])
            if self.values["yaw"] is not None:
                out[:, rot.start + 1] = np.radians(self.values["yaw"])
        elif self.component == "expression":
            names = list(model.exp_names)
            for k, w in self.values.items():
                out[:, s["delta"].start + names.index(k)] = w
        else:
            out[:, s["gamma"]] = turned_light(out[:, s["gamma"]], self.values["azimuth"],
                                              self.values["elevation"])
        return out


def turned_light(gamma: np.ndarray, azimuth: float, elevation: float) -> np.ndarray:
    """(B, 27) SH light (3 channels x 9, docs/conventions.md's order) with each channel's
    second band turned to the direction (its length kept) and the third band zero."""
    a, e = np.radians(azimuth), np.radians(elevation)
    d = np.array([np.sin(a) * np.cos(e), np.sin(e), np.cos(a) * np.cos(e)])  # x, y, z
    g = np.array(gamma, dtype=np.float64).reshape(len(gamma), 3, 9)
    strength = np.linalg.norm(g[:, :, 1:4], axis=-1, keepdims=True)
    g[:, :, 1:4] = strength * d[[1, 2, 0]]  # Y1-1 ~ y, Y10 ~ z, Y11 ~ x
    g[:, :, 4:] = 0.0
    return g.reshape(len(gamma), 27)


@dataclass
class EditResult:
    """Sources and edits of B faces: `sources` (B, 64, 64, 3) linear RGB and their readings
    `codes` (B, size); per edit name, the faces (B, 64, 64, 3), the target codes and the
    edited faces' readings (B, size)."""

    sources: np.ndarray
    codes: np.ndarray
    edits: list
    faces: dict
    targets: dict
    readings: dict


def edit_latents(rig: Rig, z: torch.Tensor, edits: list, draw=None) -> EditResult:
    """Every edit of every latent z (B, LATENT); `draw` (z -> (B, 3, 64, 64) images) draws
    the faces, by default the generator (an embedded portrait passes its own, `pie`)."""
    from .generator import to_linear

    reader = rig.reader
    draw = draw or reader.generator
    with torch.no_grad():
        generated = draw(z)
        codes = reader.read_images(reader.view(generated))
        out = EditResult(to_linear(generated), codes.double().numpy(), list(edits), {}, {}, {})
        for edit in edits:
            target = edit.target(reader.model, out.codes)
            zt = rig.edit(z, torch.from_numpy(target).float(), edit.component, codes)
            faces = draw(zt)
            out.faces[edit.name] = to_linear(faces)
            out.targets[edit.name] = target
            out.readings[edit.name] = reader.read_images(reader.view(faces)).double().numpy()
    return out


def mix_latents(rig: Rig, z: torch.Tensor, component: str) -> np.ndarray:
    """Style mixing through the rig (ch. 7.7.2, Fig. 7.5): (B, B, 64, 64, 3), row i's
    `component` (pose, expression or light) given to column j's face."""
    from .generator import to_linear

    reader = rig.reader
    with torch.no_grad():
        codes = reader.read(z)
        part = rig.controls.parts[component]
        rows = []
        for i in range(len(z)):
            target = codes.clone()
            target[:, part] = codes[i:i + 1, part]
            rows.append(to_linear(reader.generator(rig.edit(z, target, component, codes))))
    return np.stack(rows)


def upsampled(images: np.ndarray, factor: int = 4) -> np.ndarray:
    """(..., H, W, 3) -> (..., factor H, factor W, 3) by pixel repetition (the faces are
    64 px; the PNGs show their pixels as they are)."""
    return np.repeat(np.repeat(images, factor, -3), factor, -2)


def reconstruction(rig: Rig, code: np.ndarray, face: np.ndarray) -> np.ndarray:
    """(H, W, 3): the reader's face model render of `code` over the face (64, 64, 3) linear
    RGB as the reader sees it (the view)."""
    from ..data.color import linear_to_srgb
    from ..integrators.render import render_fitted

    reader = rig.reader
    model = reader.model
    c = model.layout().split(code)
    render = render_fitted(model, code, model.shape(c.alpha, c.delta), reader.camera, "raster")
    srgb = torch.from_numpy(linear_to_srgb(face).astype(np.float32)).permute(2, 0, 1)[None]
    with torch.no_grad():
        view = reader.view(2 * srgb - 1)[0].numpy()
    covered = render.sum(-1, keepdims=True) > 0
    return np.where(covered, render, view).astype(np.float32)


def reading_summary(model, target: np.ndarray, reading: np.ndarray, component: str) -> dict:
    """What a reading reached of a target, in the component's units."""
    s = model.layout().slices()
    if component == "pose":
        r = s["rotation"]
        return {"target_pitch_yaw_deg": np.degrees(target[r][:2]).round(2).tolist(),
                "read_pitch_yaw_deg": np.degrees(reading[r][:2]).round(2).tolist()}
    part = s["delta" if component == "expression" else "gamma"]
    return {"distance_to_target": float(np.linalg.norm(reading[part] - target[part]))}


def write_edits(out, rig: Rig, result: EditResult, names: list | None = None,
                mix: np.ndarray | None = None) -> list[str]:
    """PNGs of each source, edit and reconstruction, contact_sheet.png (a row per face:
    the source, then each edit; under it, the reconstructions), mixing.png when given, and
    edits.json; returns the files written."""
    import json
    from pathlib import Path

    from ..data.images import write_png
    from ..fileio import atomic_write_text

    out = Path(out)
    model = rig.reader.model
    names = names or [f"face{k:02d}" for k in range(len(result.sources))]
    written, rows, report = [], [], []
    size = upsampled(result.sources[:1])[0].shape[0]
    for k, name in enumerate(names):
        faces = [upsampled(result.sources[k])] + \
            [upsampled(result.faces[e.name][k]) for e in result.edits]
        recs = [reconstruction(rig, result.codes[k], result.sources[k])] + \
            [reconstruction(rig, result.readings[e.name][k], result.faces[e.name][k])
             for e in result.edits]
        recs = [_resized(r, size) for r in recs]
        write_png(out / f"{name}.png", faces[0])
        write_png(out / f"{name}_reconstruction.png", recs[0])
        written += [f"{name}.png", f"{name}_reconstruction.png"]
        entry = {"face": name, "edits": []}
        for e, face, rec in zip(result.edits, faces[1:], recs[1:], strict=True):
            write_png(out / f"{name}_{e.name}.png", face)
            write_png(out / f"{name}_{e.name}_reconstruction.png", rec)
            written += [f"{name}_{e.name}.png", f"{name}_{e.name}_reconstruction.png"]
            entry["edits"].append({"edit": e.name, "component": e.component, **e.values,
                                   **reading_summary(model, result.targets[e.name][k],
                                                     result.readings[e.name][k],
                                                     e.component)})
        report.append(entry)
        rows += [np.concatenate(faces, 1), np.concatenate(recs, 1)]
    write_png(out / "contact_sheet.png", np.concatenate(rows, 0))
    written.append("contact_sheet.png")
    if mix is not None:
        grid = upsampled(mix)
        write_png(out / "mixing.png", np.concatenate([np.concatenate(list(r), 1)
                                                      for r in grid], 0))
        written.append("mixing.png")
    atomic_write_text(out / "edits.json", json.dumps(report, indent=1))
    return written + ["edits.json"]


def _resized(image: np.ndarray, size: int) -> np.ndarray:
    from ..data.images import area_resize

    return image if image.shape[0] == size else area_resize(image, size, size)
