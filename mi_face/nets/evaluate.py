"""Evaluation of an encoder on a corpus with ground truth (`mi-face eval CHECKPOINT DATA`).

Per image: geometric error (mm, per-vertex distance over the face area after a similarity
alignment; `*_inner_mm` over the inner face, within 95 mm of the nose tip), split into what
the identity and the expression cost (the error of the predicted identity under the true
expression, and of the true identity under the predicted expression,
each next to its do-nothing baseline: the mean identity, the neutral expression), photometric
error (mean RGB L2 in [0, 1] between the image and the raster of the prediction over the true
face mask), landmark error (px, visible landmarks), depth error (mm, between the predicted and
the true translation along the optical axis; the alignment of the geometric error hides it, as a
larger face farther away looks the same), and the encoder's inference time per image; next to
the mean-face baseline under the same alignment (for the depth, the mean code's distance).
For blendshape models also the share of predicted weights at 0 next to the true codes' share
(a head whose weights all sit at 0 predicts no expression).

A multi-level network (`nets.multilevel`) is scored at its base level as above and at its
final level (`*_final`: the base plus the correctives, rendered with the final light), with the
correctives' mean size. The truth is the corpus' model (`truth_model`), which has more identity
modes than the trained one when the run kept fewer (`identity_modes`).
"""

from __future__ import annotations

import time

import numpy as np
import torch

from ..metrics import (
    depth_error,
    geometric_error,
    inner_face_mask,
    landmark_error,
    photometric_error,
)


def geometry_parts(model, code, truth, V_true: np.ndarray, truth_model=None) -> dict:
    """What the identity and the expression of a predicted code cost (mm): the predicted
    identity under the true expression and the true identity (of `truth_model`, default
    `model`) under the predicted expression (their do-nothing counterparts are
    `mean_face_errors`)."""
    tm = model if truth_model is None else truth_model
    return {"identity_mm": geometric_error(model, model.shape(code.alpha, truth.delta), V_true),
            "expression_mm": geometric_error(model, tm.shape(truth.alpha, code.delta), V_true)}


def mean_face_errors(model, truth, V_true: np.ndarray) -> dict:
    """The do-nothing baseline of one image (mm): the mean face, and split as
    `geometry_parts` splits a prediction, the mean identity under the true expression and the
    true identity under the neutral expression."""
    mean_id, neutral = np.zeros_like(truth.alpha), np.zeros_like(truth.delta)
    return {"geometric_mm": geometric_error(model, model.mean_shape.astype(np.float64), V_true),
            "identity_mm": geometric_error(model, model.shape(mean_id, truth.delta), V_true),
            "expression_mm": geometric_error(model, model.shape(truth.alpha, neutral), V_true)}


def predicted_batches(encoder, corpus, n: int, batch: int = 8):
    """(batch of corpus items, predicted codes (B, size) float64, encoder seconds) for the
    first n images, `batch` at a time, without gradients; a multi-level network's codes are
    its base level's."""
    for b, out, seconds in _predictions(encoder, corpus, n, batch):
        yield b, _base_codes(out), seconds


def _predictions(encoder, corpus, n: int, batch: int):
    for start in range(0, n, batch):
        b = corpus.get(list(range(start, min(n, start + batch))))
        images = torch.from_numpy(b["images"]).permute(0, 3, 1, 2).contiguous()
        t0 = time.perf_counter()
        with torch.no_grad():
            out = encoder(images)
        yield b, out, time.perf_counter() - t0


def _base_codes(out) -> np.ndarray:
    return (out if isinstance(out, torch.Tensor) else out.base).double().numpy()


def evaluate(encoder, model, camera, corpus, n_images: int | None = None,
             batch: int = 8, truth_model=None) -> dict:
    from ..errors import ConfigError
    from .fml import FMLNet
    from .multilevel import MultiLevelNet

    if n_images is not None and n_images < 1:
        raise ConfigError(f"--images must be at least 1, got {n_images}")
    size = corpus.manifest.get("size")
    if size is not None and (size, size) != (camera.width, camera.height):
        raise ConfigError(f"the encoder reads {camera.width}x{camera.height} images, the "
                          f"corpus holds {size}x{size}; evaluate on a corpus of its size")
    if corpus.manifest.get("renderer") == "photos":
        raise ConfigError("a corpus of real photos has no true codes to measure against; "
                          "measure real faces with `mi-face bench real --init CHECKPOINT`")
    if isinstance(encoder, FMLNet):
        return evaluate_fml(encoder, model, camera, corpus, n_images, truth_model)
    truth_model = model if truth_model is None else truth_model
    lay, truth_lay = model.layout(), truth_model.layout()
    multilevel = isinstance(encoder, MultiLevelNet)
    final = {k: [] for k in ("geometric_final_mm", "geometric_final_inner_mm",
                             "photometric_final", "corrective_mm")} if multilevel else {}
    n = len(corpus) if n_images is None else min(n_images, len(corpus))
    geo, inner, base, photo, lmk, ms, depth, depth_base = [], [], [], [], [], [], [], []
    mean_translation = lay.default().translation
    blendshapes = model.expression_kind == "blendshape"
    parts = {k: [] for k in ("identity_mm", "identity_baseline_mm", "expression_mm",
                             "expression_baseline_mm")
             + (("blendshapes_off", "blendshapes_off_true") if blendshapes else ())}
    was_training = encoder.training
    encoder.eval()
    for b, out, seconds in _predictions(encoder, corpus, n, batch):
        X = _base_codes(out)
        ms.append(1e3 * seconds / len(X))
        for j in range(len(X)):
            truth = truth_lay.split(b["codes"][j].astype(np.float64))
            V_true = truth_model.shape(truth.alpha, truth.delta)
            c = lay.split(X[j])
            V = model.shape(c.alpha, c.delta)
            geo.append(geometric_error(model, V, V_true))
            mask = inner_face_mask(model, V_true)
            inner.append(geometric_error(model, V, V_true, mask))
            depth.append(depth_error(c.translation, truth.translation))
            depth_base.append(depth_error(mean_translation, truth.translation))
            for key, value in geometry_parts(model, c, truth, V_true, truth_model).items():
                parts[key].append(value)
            mean_face = mean_face_errors(truth_model, truth, V_true)
            base.append(mean_face["geometric_mm"])
            for key in ("identity", "expression"):
                parts[f"{key}_baseline_mm"].append(mean_face[f"{key}_mm"])
            if blendshapes:
                parts["blendshapes_off"].append(np.mean(c.delta == 0))
                parts["blendshapes_off_true"].append(np.mean(truth.delta == 0))
            photo.append(photometric_error(model, camera, X[j], V, b["images"][j],
                                           b["masks"][j]))
            lmk.append(landmark_error(model, camera, X[j], V, b["landmarks"][j],
                                      b["confidence"][j]))
            if multilevel:
                F_g = out.vertex_offset[j].double().numpy().reshape(-1, 3)
                F_r = out.albedo_offset[j].double().numpy().reshape(-1, 3)
                V_f = V + F_g
                final["geometric_final_mm"].append(geometric_error(model, V_f, V_true))
                final["geometric_final_inner_mm"].append(geometric_error(model, V_f, V_true,
                                                                         mask))
                final["photometric_final"].append(photometric_error(
                    model, camera, out.final(lay)[j].double().numpy(), V_f, b["images"][j],
                    b["masks"][j], model.albedo(c.beta) + F_r))
                final["corrective_mm"].append(float(np.linalg.norm(
                    F_g[model.face_mask], axis=1).mean()))
    encoder.train(was_training)
    return {"images": n, "geometric_mm": float(np.mean(geo)),
            "geometric_inner_mm": float(np.mean(inner)),
            "geometric_std_mm": float(np.std(geo)), "baseline_mm": float(np.mean(base)),
            **{k: float(np.mean(v)) for k, v in parts.items()},
            **{k: float(np.mean(v)) for k, v in final.items()},
            "photometric": float(np.mean(photo)), "landmark_px": float(np.mean(lmk)),
            "depth_mm": float(np.mean(depth)), "depth_baseline_mm": float(np.mean(depth_base)),
            "inference_ms": float(np.mean(ms))}


def evaluate_fml(net, model, camera, corpus, n_images: int | None = None,
                 truth_model=None, per_image: bool = False) -> dict:
    """FML on a multi-frame corpus (M frames per person), per frame: the geometric error of
    the reconstruction from all M frames of its person (`geometric_mm`) and from the frame
    alone (`geometric_single_mm`), the learned identity's error under the true expression
    (`identity_mm`, `identity_single_mm`), the photometric error of the multi-frame
    reconstruction and its landmark error, next to the mean face (`baseline_mm`,
    `identity_baseline_mm`: the mean identity under the true expression). `per_image` adds
    every frame's values (`per_image`: lists in corpus order), for paired comparisons."""
    from .fml import frame_model

    truth_model = model if truth_model is None else truth_model
    frames = corpus.manifest.get("frames", 1)
    n = len(corpus) if n_images is None else min(n_images, len(corpus))
    n = max(frames, n - n % frames)  # whole people, at least one
    if len(corpus) < n or len(corpus) % frames:
        from ..errors import ConfigError

        raise ConfigError(f"FML is scored on whole people of {frames} frames; this corpus "
                          f"has {len(corpus)} images")
    fm = frame_model(model)
    lay, truth_lay = fm.layout(), truth_model.layout()
    rows = {k: [] for k in ("geometric_mm", "geometric_single_mm", "geometric_inner_mm",
                            "geometric_single_inner_mm", "identity_mm", "identity_single_mm",
                            "baseline_mm", "identity_baseline_mm", "photometric",
                            "landmark_px")}
    ms = []
    was_training = net.training
    net.eval()
    for start in range(0, n, frames):
        b = corpus.get(list(range(start, start + frames)))
        images = torch.from_numpy(b["images"]).permute(0, 3, 1, 2).contiguous()
        t0 = time.perf_counter()
        with torch.no_grad():
            together = net(images, frames)
            ms.append(1e3 * (time.perf_counter() - t0) / frames)
            alone = [net(images[f:f + 1], 1) for f in range(frames)]
        for f in range(frames):
            truth = truth_lay.split(b["codes"][f].astype(np.float64))
            V_true = truth_model.shape(truth.alpha, truth.delta)
            true_expression = fm.shape(None, truth.delta)
            mask = inner_face_mask(model, V_true)
            for key, code, row in (("", together, f), ("_single", alone[f], 0)):
                x = code.frames[row].double().numpy()
                offset = code.vertex_offset[row].double().numpy().reshape(-1, 3)
                V = fm.shape(None, lay.split(x).delta) + offset
                rows[f"geometric{key}_mm"].append(geometric_error(model, V, V_true))
                rows[f"geometric{key}_inner_mm"].append(geometric_error(model, V, V_true, mask))
                rows[f"identity{key}_mm"].append(geometric_error(
                    model, true_expression + offset, V_true))
                if not key:
                    albedo = together.albedo[row].double().numpy().reshape(-1, 3)
                    rows["photometric"].append(photometric_error(
                        fm, camera, x, V, b["images"][f], b["masks"][f], albedo))
                    rows["landmark_px"].append(landmark_error(
                        fm, camera, x, V, b["landmarks"][f], b["confidence"][f]))
            baseline = mean_face_errors(truth_model, truth, V_true)
            rows["baseline_mm"].append(baseline["geometric_mm"])
            rows["identity_baseline_mm"].append(baseline["identity_mm"])
    net.train(was_training)
    out = {"images": n, "frames": frames, **{k: float(np.mean(v)) for k, v in rows.items()},
           "inference_ms": float(np.mean(ms))}
    if per_image:
        out["per_image"] = {k: [float(a) for a in v] for k, v in rows.items()}
    return out
