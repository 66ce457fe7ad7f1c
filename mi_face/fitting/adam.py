"""The Adam variant of Opt: first-order descent on the same energy, for comparison.

Uses the fused energy + gradient (`mi_face.energy.Energy`) with fresh vertex samples per step.
Per-part learning rates put the unknowns on comparable scales (prior units for alpha, delta,
beta; radians, millimetres and SH units for pose and light).
"""

from __future__ import annotations

import time

import numpy as np

from ..camera import Camera
from ..energy import Energy, LaneSampler
from ..losses import LossWeights, image_tensor
from .problem import OPT_PHASES, OPT_WEIGHTS, Observation, OptResult, landmark_lanes_args

LEARNING_RATES = {"alpha": 0.03, "delta": 0.02, "beta": 0.03, "rotation": 0.003,
                  "translation": 0.5, "gamma": 0.01}


def adam(model, camera: Camera, x0: np.ndarray, obs: Observation, iterations: int = 200,
         stage: str = "all", weights: LossWeights = OPT_WEIGHTS, samples: int | None = 2000,
         seed: int = 0, progress=None) -> OptResult:
    t0 = time.perf_counter()
    lay = model.layout()
    s = lay.slices()
    energy = Energy(model, camera, weights)
    sampler = LaneSampler(model.face_vertices, samples, seed)
    lr = np.zeros(lay.size)
    for p in (OPT_PHASES[stage] if isinstance(stage, str) else stage):
        lr[s[p]] = LEARNING_RATES[p]
    target = image_tensor(obs.image)
    x = np.asarray(x0, dtype=np.float64).copy()
    m1, m2 = np.zeros_like(x), np.zeros_like(x)
    b1, b2, eps = 0.9, 0.999, 1e-8
    out = OptResult(x=x)
    landmarks = landmark_lanes_args(model, obs, weights, camera, x)
    for it in range(iterations):
        lanes = sampler.draw(1, *landmarks)
        e, g = energy.value_and_grad(x[None], target, lanes.vertex_ids, lanes.landmark_targets)
        g = np.nan_to_num(g[0].astype(np.float64))
        m1 = b1 * m1 + (1 - b1) * g
        m2 = b2 * m2 + (1 - b2) * g * g
        x = x - lr * (m1 / (1 - b1 ** (it + 1))) / (np.sqrt(m2 / (1 - b2 ** (it + 1))) + eps)
        if model.expression_kind == "blendshape":
            x[s["delta"]] = np.clip(x[s["delta"]], 0.0, 1.0)
        out.energies.append(float(e[0]))
        if progress and (it + 1) % max(1, iterations // 5) == 0:
            progress(f"    Adam[{stage}] {it + 1}/{iterations}: energy {float(e[0]):.5f}")
    out.x, out.seconds = x, time.perf_counter() - t0
    return out
