"""A fitted clip as an animation: one identity, per-frame expression and head pose, exported as
the files animators use.

    track = Animation(times, alpha, delta, rotation, translation)    # (F,), (n_id,), (F, n_exp)...
    write_live_link_csv(path, model, track)    # blendshape curves, Live Link Face's CSV layout
    write_gltf(path, model, track, camera)     # mesh + morph targets + animation, a .glb

The glTF file holds the person's neutral mesh (identity applied, no expression) with one
morph target per expression mode (the model's sigma-scaled basis, so a morph weight is the
code's delta) named in `extras.targetNames` (Blender's importer makes them shape keys), an
animation of the morph weights and of the head node's rotation and translation, and the
video's camera. Its frame is glTF's (metres, y up, the camera at the origin looking down -z):
the view frame of docs/conventions.md scaled to metres, so a frame's mesh in the scene is the
fit's posed mesh as the video's camera saw it.

The CSV follows Live Link Face (Epic's iPhone app): `Timecode` (HH:MM:SS:FF.mmm),
`BlendShapeCount`, the 52 ARKit blendshapes in ARKit's order, `HeadYaw`, `HeadPitch`,
`HeadRoll` and six eye angles (zero: no model here has eyeball rotations). A model whose
expression names are ARKit's in ICT-FaceKit's spelling (`eyeBlink_L`) maps onto them: `_L`/`_R`
become `Left`/`Right`, where ARKit has one shape for ICT's two (`browInnerUp`, `cheekPuff`)
it takes their mean, and `tongueOut`, which ICT lacks, is 0. Any other model writes its own
expression names after the first two columns. Head angles are in radians, the code's Euler
angles (yaw about the model's y axis, pitch about x, roll about z: docs/conventions.md).
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass

import numpy as np

# Live Link Face's blendshape columns: ARKit's ARFaceAnchor.BlendShapeLocation order.
LIVE_LINK_BLENDSHAPES = (
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft",
    "EyeSquintLeft", "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight",
    "EyeLookOutRight", "EyeLookUpRight", "EyeSquintRight", "EyeWideRight", "JawForward",
    "JawLeft", "JawRight", "JawOpen", "MouthClose", "MouthFunnel", "MouthPucker", "MouthLeft",
    "MouthRight", "MouthSmileLeft", "MouthSmileRight", "MouthFrownLeft", "MouthFrownRight",
    "MouthDimpleLeft", "MouthDimpleRight", "MouthStretchLeft", "MouthStretchRight",
    "MouthRollLower", "MouthRollUpper", "MouthShrugLower", "MouthShrugUpper", "MouthPressLeft",
    "MouthPressRight", "MouthLowerDownLeft", "MouthLowerDownRight", "MouthUpperUpLeft",
    "MouthUpperUpRight", "BrowDownLeft", "BrowDownRight", "BrowInnerUp", "BrowOuterUpLeft",
    "BrowOuterUpRight", "CheekPuff", "CheekSquintLeft", "CheekSquintRight", "NoseSneerLeft",
    "NoseSneerRight", "TongueOut")
LIVE_LINK_POSE = ("HeadYaw", "HeadPitch", "HeadRoll", "LeftEyeYaw", "LeftEyePitch",
                  "LeftEyeRoll", "RightEyeYaw", "RightEyePitch", "RightEyeRoll")
MM_TO_M = 1e-3


@dataclass(frozen=True)
class Animation:
    """A clip's fit: `times` (F,) s, the identity `alpha` (n_id,), per frame `delta`
    (F, n_exp), `rotation` (F, 3) Euler angles (pitch, yaw, roll) rad and `translation`
    (F, 3) mm in the camera frame; `fps` for the CSV's timecode frames."""

    times: np.ndarray
    alpha: np.ndarray
    delta: np.ndarray
    rotation: np.ndarray
    translation: np.ndarray
    fps: float = 30.0

    def posed(self, model, k: int) -> np.ndarray:
        """(N, 3) frame k's vertices in the camera frame (mm)."""
        from ..camera import pose_to_camera

        R, t = pose_to_camera(self.rotation[k], self.translation[k])
        return model.shape(self.alpha, self.delta[k]) @ R.T + t


def arkit_columns(names) -> np.ndarray | None:
    """(52, n_exp) the matrix taking a model's expression weights to ARKit's 52 in Live Link
    order, or None when the model's names are not ARKit's (see the module docstring)."""
    index = {n: i for i, n in enumerate(names)}
    M = np.zeros((len(LIVE_LINK_BLENDSHAPES), len(names)))
    found = 0
    for row, arkit in enumerate(LIVE_LINK_BLENDSHAPES):
        name = arkit[0].lower() + arkit[1:]  # ARKit's own spelling: jawLeft, eyeBlinkLeft
        sided = name
        for side, suffix in (("Left", "_L"), ("Right", "_R")):
            if name.endswith(side):
                sided = name[:-len(side)] + suffix  # ICT's: eyeBlink_L
                break
        if name in index or sided in index:
            M[row, index.get(name, index.get(sided))] = 1.0
            found += 1
        elif f"{name}_L" in index and f"{name}_R" in index:
            M[row, [index[f"{name}_L"], index[f"{name}_R"]]] = 0.5
            found += 1
    # A model with a handful of coincidental names is not an ARKit rig.
    return M if found >= len(LIVE_LINK_BLENDSHAPES) // 2 else None


def timecode(t: float, fps: float) -> str:
    """Live Link Face's timecode of `t` seconds: HH:MM:SS:FF.mmm (FF the frame in the second,
    mmm its fraction)."""
    whole = int(np.floor(t))
    frames = (t - whole) * fps
    h, m, s = whole // 3600, whole // 60 % 60, whole % 60
    return f"{h:02d}:{m:02d}:{s:02d}:{int(frames):02d}.{round(1000 * (frames % 1)) % 1000:03d}"


def write_live_link_csv(path: str | os.PathLike, model, track: Animation) -> None:
    """The blendshape curves and head angles per frame (see the module docstring)."""
    import csv
    import io

    from ..fileio import atomic_write_text

    M = arkit_columns(model.exp_names) if model.exp_names else None
    names = list(LIVE_LINK_BLENDSHAPES) if M is not None else \
        list(model.exp_names or (f"exp{i:03d}" for i in range(model.n_exp)))
    weights = track.delta @ M.T if M is not None else track.delta
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["Timecode", "BlendShapeCount", *names, *LIVE_LINK_POSE])
    for k, t in enumerate(track.times):
        pitch, yaw, roll = track.rotation[k]
        w.writerow([timecode(float(t), track.fps), len(names),
                    *(f"{v:.6f}" for v in weights[k]),
                    *(f"{v:.6f}" for v in (yaw, pitch, roll)), *(["0.000000"] * 6)])
    atomic_write_text(path, buf.getvalue())


def _node_pose(track: Animation) -> tuple[np.ndarray, np.ndarray]:
    """Per frame the head node's rotation quaternion (F, 4) (x, y, z, w) and translation
    (F, 3) m in glTF's frame: the view frame of the camera frame's pose."""
    from scipy.spatial.transform import Rotation

    from ..camera import VIEW_FROM_OPENCV, pose_to_camera

    quats, moves = [], []
    for r, t in zip(track.rotation, track.translation, strict=True):
        R, t = pose_to_camera(r, t)
        quats.append(Rotation.from_matrix(VIEW_FROM_OPENCV @ R).as_quat())
        moves.append(VIEW_FROM_OPENCV @ t * MM_TO_M)
    return np.array(quats, np.float32), np.array(moves, np.float32)


def write_gltf(path: str | os.PathLike, model, track: Animation, camera,
               colors: np.ndarray | None = None) -> None:
    """The animation as a binary glTF 2.0 file (.glb; see the module docstring). `colors`
    (N, 3) linear RGB: vertex colours (the fitted albedo)."""
    from ..fileio import atomic_write_bytes

    chunks: list[bytes] = []
    views, accessors = [], []

    def add(array: np.ndarray, kind: str, component: int, target: int | None = None,
            bounds: bool = False) -> int:
        data = np.ascontiguousarray(array).tobytes()
        offset = sum(len(c) for c in chunks)
        chunks.append(data + b"\0" * (-len(data) % 4))
        view = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        views.append(view)
        acc = {"bufferView": len(views) - 1, "componentType": component,
               "count": int(array.shape[0]), "type": kind}
        if bounds:
            flat = array.reshape(array.shape[0], -1)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        accessors.append(acc)
        return len(accessors) - 1

    FLOAT, UINT = 5126, 5125
    ARRAY, ELEMENTS = 34962, 34963
    neutral = (model.shape(track.alpha, None) * MM_TO_M).astype(np.float32)
    attributes = {"POSITION": add(neutral, "VEC3", FLOAT, ARRAY, bounds=True)}
    if colors is not None:
        attributes["COLOR_0"] = add(np.clip(colors, 0, 1).astype(np.float32), "VEC3", FLOAT,
                                    ARRAY)
    indices = add(model.triangles.astype(np.uint32).ravel(), "SCALAR", UINT, ELEMENTS)
    targets = [{"POSITION": add((model.exp_basis[k] * MM_TO_M).astype(np.float32), "VEC3",
                                FLOAT, ARRAY, bounds=True)} for k in range(model.n_exp)]
    names = list(model.exp_names or (f"exp{i:03d}" for i in range(model.n_exp)))
    times = np.asarray(track.times, np.float32) - np.float32(track.times[0])
    quats, moves = _node_pose(track)
    t_in = add(times, "SCALAR", FLOAT, bounds=True)
    samplers = [{"input": t_in, "output": add(track.delta.astype(np.float32).ravel(), "SCALAR",
                                              FLOAT), "interpolation": "LINEAR"},
                {"input": t_in, "output": add(quats, "VEC4", FLOAT), "interpolation": "LINEAR"},
                {"input": t_in, "output": add(moves, "VEC3", FLOAT), "interpolation": "LINEAR"}]
    doc = {
        "asset": {"version": "2.0", "generator": "mi_face"},
        "scene": 0,
        "scenes": [{"nodes": [0, 1]}],
        "nodes": [{"name": "face", "mesh": 0, "rotation": quats[0].tolist(),
                   "translation": moves[0].tolist()},
                  {"name": "camera", "camera": 0}],
        "meshes": [{"name": model.name, "weights": [0.0] * model.n_exp,
                    "primitives": [{"attributes": attributes, "indices": indices, "mode": 4,
                                    "targets": targets}],
                    "extras": {"targetNames": names}}],
        "cameras": [{"type": "perspective", "perspective": {
            "yfov": float(2 * np.arctan(0.5 * camera.height / camera.fy)),
            "aspectRatio": camera.width / camera.height, "znear": 0.01, "zfar": 100.0}}],
        "animations": [{"name": "fit", "samplers": samplers, "channels": [
            {"sampler": 0, "target": {"node": 0, "path": "weights"}},
            {"sampler": 1, "target": {"node": 0, "path": "rotation"}},
            {"sampler": 2, "target": {"node": 0, "path": "translation"}}]}],
        "bufferViews": views,
        "accessors": accessors,
    }
    binary = b"".join(chunks)
    doc["buffers"] = [{"byteLength": len(binary)}]
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)
    glb = (struct.pack("<III", 0x46546C67, 2, 12 + 8 + len(text) + 8 + len(binary)) +
           struct.pack("<II", len(text), 0x4E4F534A) + text +
           struct.pack("<II", len(binary), 0x004E4942) + binary)
    atomic_write_bytes(path, glb)
