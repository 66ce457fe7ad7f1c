"""How well a RigNet edits held-out latents (issue 48's targets, docs/stylerig.md).

    report = measure_rig(rig, held_out_corpus)

Every edit is read back by the rig's own reader (the MoFA encoder on the edited face):
- pose: the yaw, or the pitch, set to a target drawn uniformly in +-`POSE_RANGE` degrees (the
  other angles kept); the edit succeeds when both read angles are within `POSE_TOLERANCE`
  degrees of the target's (the edited one of its target, the other of the source's);
- expression and light: the target is another held-out face's reading of the component (a
  transfer, as the chapter's mixing); the edit succeeds when the read component is nearer the
  target's than the source's;
- what must not move: the identity shape (the reading's identity coefficients as a neutral
  mesh, mm RMS over vertices) against the spread between the held-out faces' identities
  (mean RMS between pairs), and each other component's change.
"""

from __future__ import annotations

import numpy as np
import torch

from .stylerig import COMPONENTS, Rig, RigCorpus

POSE_RANGE = 30.0  # degrees
POSE_TOLERANCE = 5.0  # degrees


def identity_shapes(model, codes: np.ndarray) -> np.ndarray:
    """(B, N, 3) mm: the neutral mesh of each code's identity coefficients."""
    lay = model.layout()
    alpha = np.asarray(codes)[:, lay.slices()["alpha"]]
    return model.mean_shape[None] + np.einsum("bk,knd->bnd", alpha, model.id_basis)


def rms_mm(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(B,) RMS over vertices of the distance between meshes (B, N, 3)."""
    return np.sqrt(((a - b) ** 2).sum(-1).mean(-1))


def identity_spread(model, codes: np.ndarray) -> float:
    """The mean RMS (mm) between the identity shapes of all pairs of codes."""
    shapes = identity_shapes(model, codes)
    d = [rms_mm(shapes[i:i + 1], shapes[i + 1:]) for i in range(len(shapes) - 1)]
    return float(np.concatenate(d).mean())


def read_edits(rig: Rig, z: np.ndarray, targets: np.ndarray, component: str,
               batch: int = 32) -> np.ndarray:
    """The reader's codes (B, size) of the latents whose `component` was edited towards
    the target codes (B, size)."""
    out = []
    with torch.no_grad():
        for s in range(0, len(z), batch):
            zt = torch.from_numpy(z[s:s + batch]).float()
            edited = rig.edit(zt, torch.from_numpy(targets[s:s + batch]).float(), component)
            out.append(rig.reader.read(edited).double().numpy())
    return np.concatenate(out)


POSE_AXES = {"pitch": 0, "yaw": 1}  # their places in the code's rotation


def pose_targets(codes: np.ndarray, layout, seed: int, axis: str = "yaw") -> np.ndarray:
    """The codes with the `axis` angle (yaw or pitch) drawn uniformly in +-POSE_RANGE
    degrees."""
    rot = layout.slices()["rotation"]
    rng = np.random.default_rng([seed, POSE_AXES[axis]])
    out = np.array(codes, copy=True)
    out[:, rot.start + POSE_AXES[axis]] = np.radians(rng.uniform(-POSE_RANGE, POSE_RANGE,
                                                                 len(codes)))
    return out


def transfer_targets(codes: np.ndarray, layout, component: str, seed: int) -> np.ndarray:
    """The codes with `component` from another face's code (a derangement of the rows)."""
    part = layout.slices()[COMPONENTS[component]]
    n = len(codes)
    rng = np.random.default_rng(seed)
    donor = (np.arange(n) + rng.integers(1, n)) % n
    out = np.array(codes, copy=True)
    out[:, part] = codes[donor, part]
    return out


def kept_components(layout, source: np.ndarray, edited: np.ndarray, edited_name: str,
                    model) -> dict:
    """How far the components that the edit must keep moved: the identity shape (mm) and
    each other component (rotation in degrees, others as the RMS of their coefficients)."""
    s = layout.slices()
    moved = {"identity_mm": float(rms_mm(identity_shapes(model, source),
                                         identity_shapes(model, edited)).mean())}
    for name, part in COMPONENTS.items():
        if name == edited_name:
            continue
        d = edited[:, s[part]] - source[:, s[part]]
        moved[name] = float(np.degrees(np.abs(d)).mean()) if name == "pose" else \
            float(np.sqrt((d ** 2).mean(1)).mean())
    return moved


def pose_errors(layout, targets: np.ndarray, read: np.ndarray) -> np.ndarray:
    """(B, 2) degrees: the read pitch and yaw's distance from the target's."""
    rot = layout.slices()["rotation"]
    return np.degrees(np.abs(read[:, rot.start:rot.start + 2] -
                             targets[:, rot.start:rot.start + 2]))


def pose_report(model, layout, source: np.ndarray, targets: np.ndarray, rig: Rig, z,
                spread: float, read: np.ndarray | None = None) -> dict:
    """The pose figures of edits towards `targets` (read by the rig's reader from its edits
    of z, or given as `read`)."""
    read = read_edits(rig, z, targets, "pose") if read is None else read
    err = pose_errors(layout, targets, read)
    identity = rms_mm(identity_shapes(model, source), identity_shapes(model, read))
    return {"within_tolerance": float((err.max(1) <= POSE_TOLERANCE).mean()),
            "pitch_error_deg": float(np.median(err[:, 0])),
            "yaw_error_deg": float(np.median(err[:, 1])),
            "requested_change_deg": float(pose_errors(layout, targets, source).max(1).mean()),
            "identity_moved_mm": float(identity.mean()),
            "identity_ratio": float(identity.mean() / spread),
            "kept": kept_components(layout, source, read, "pose", model)}


def measure_rig(rig: Rig, corpus: RigCorpus, seed: int = 0) -> dict:
    """The edit figures of merit on the held-out `corpus` (see the module docstring)."""
    model, lay = rig.reader.model, rig.reader.layout
    s = lay.slices()
    source = corpus.codes
    spread = identity_spread(model, source)
    report = {"faces": len(corpus), "identity_spread_mm": spread}

    report["pose"] = {axis: pose_report(model, lay, source, pose_targets(source, lay, seed, axis),
                                        rig, corpus.z, spread) for axis in POSE_AXES}
    for name in ("expression", "light"):
        part = s[COMPONENTS[name]]
        targets = transfer_targets(source, lay, name, seed)
        edited = read_edits(rig, corpus.z, targets, name)
        to_target = np.linalg.norm(edited[:, part] - targets[:, part], axis=1)
        to_source = np.linalg.norm(edited[:, part] - source[:, part], axis=1)
        between = np.linalg.norm(targets[:, part] - source[:, part], axis=1)
        report[name] = {
            "closer_to_target": float((to_target < to_source).mean()),
            "distance_to_target": float(to_target.mean()),
            "distance_to_source": float(to_source.mean()),
            "source_to_target": float(between.mean()),
            "kept": kept_components(lay, source, edited, name, model)}
    return report


def optimised_pose_edits(reader, z: np.ndarray, source: np.ndarray, targets: np.ndarray,
                         spread: np.ndarray, keep: float, steps: int = 150,
                         lr: float = 0.05) -> np.ndarray:
    """The reference RigNet is measured against: each latent optimised on its own (Adam)
    until the reader reads the target yaw and pitch, with `keep` times the squared change of
    every other reading (over its `spread`, the corpus's standard deviation) as the price of
    getting there. Returns the final latents' readings (B, size). Per face and slow (a
    RigNet edit is one pass), it shows what the reader and generator allow at each price."""
    lay = reader.layout
    rot = lay.slices()["rotation"]
    angles = slice(rot.start, rot.start + 2)
    others = torch.ones(lay.size, dtype=torch.bool)
    others[angles] = False
    c0 = torch.from_numpy(source).float()
    goal = torch.from_numpy(targets[:, angles]).float()
    scale = torch.from_numpy(np.maximum(spread, 1e-6)).float()
    zz = torch.from_numpy(z).float().clone().requires_grad_(True)
    opt = torch.optim.Adam([zz], lr=lr)
    tolerance = float(np.radians(POSE_TOLERANCE))
    for _ in range(steps):
        c = reader.read(zz)
        reach = (((c[:, angles] - goal) / tolerance) ** 2).sum(1)
        kept = (((c - c0) / scale)[:, others] ** 2).sum(1)
        loss = (reach + keep * kept).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        return reader.read(zz).double().numpy()
