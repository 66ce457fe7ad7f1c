"""The video fit on the shared real clips: identity consistency, jitter, landmark error, speed.

    python benchmarks/video.py [--model ict] [--frames 120] [--clips d19 d20 ...]

Per clip of `../shared/data/real/videos/` (its first `--frames` frames at 512 px, the `auto`
detector), side by side in one process:
- identity: `fitting.video.fit_identity` on the keyframes of the clip's first half and on those
  of its second half, their distance (mm, `metrics.geometric_error`); next to it the
  frame-to-frame identity distance of independent per-frame landmark fits (what `fit --each`
  gives each frame), and the between-person distance of the clips' identities;
- jitter: the mean frame-to-frame acceleration |V(t+1) - 2 V(t) + V(t-1)| of the posed face
  vertices (mm, camera frame) of `fit_clip`'s frames and of the independent fits, and both
  fits' landmark reprojection RMS (px);
- speed: frames/s of `fit_clip` without the photometric stage (tracking, identity, per-frame
  landmarks and expression), with it, and of the per-frame pipeline `fit --each` runs
  (detection, landmark stage, Opt) on a few of the same frames.
Writes results/video_<model>.json; docs/tables.py's `video` table reads it (docs/video.md).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np


def table(result: dict) -> str:
    """The per-clip table of a run (docs/video.md), the mean, and the between-person line."""
    lines = ["| clip | frames | identity: halves (mm) | two frames fitted alone (mm) | jitter "
             "(mm): clip fit / per frame | landmark RMS (px): clip fit / per frame | frames/s: "
             "landmarks / + photometric / fit --each |", "|---|---|---|---|---|---|---|"]
    rows = result["rows"] + [{"clip": "**mean**", "frames": "", **result["summary"]}]
    for r in rows:
        lines.append(f"| {r['clip']} | {r['frames']} | {r['identity_halves_mm']:.3f} | "
                     f"{r['per_frame_identity_mm']:.3f} | {r['jitter_mm']:.2f} / "
                     f"{r['per_frame_jitter_mm']:.2f} | {r['landmark_rms_px']:.2f} / "
                     f"{r['per_frame_landmark_rms_px']:.2f} | {r['fps_landmarks']:.1f} / "
                     f"{r['fps_photometric']:.1f} / {r['fps_fit_each']:.2f} |")
    s = result["summary"]
    lines += ["", f"Between people (the clips' identities, {len(result['rows'])} clips): mean "
              f"{s['between_person_mm']:.3f} mm, least {s['between_person_min_mm']:.3f} mm."]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="ict")
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--each-frames", type=int, default=6, help="frames timed with fit --each's "
                    "per-frame pipeline")
    ap.add_argument("--clips", nargs="+")
    ap.add_argument("--identity-rounds", type=int, help="VideoSettings.identity_rounds "
                    "(default: its default); the file gets the suffix _rounds<N>")
    ap.add_argument("--init", type=Path, help="a MoFA encoder: the clips' identity from its "
                    "predictions (fit CLIP --init); the file gets the suffix _init-NAME")
    ap.add_argument("--output", type=Path, default=Path(__file__).parent / "results")
    args = ap.parse_args()

    from mi_face.bench.real import real_data_dir
    from mi_face.data.video import open_clip
    from mi_face.fitting import FitSettings, Fitter
    from mi_face.fitting.inputs import detected_observation, detector_correspondence, fit_detector
    from mi_face.fitting.landmark_init import fit_landmarks_robust
    from mi_face.fitting.video import (
        VideoSettings,
        _keyframe_picks,
        encoder_identity,
        fit_clip,
        fit_identity,
    )
    from mi_face.metrics import geometric_error
    from mi_face.model.animation import Animation
    from mi_face.model.importers import load_model

    model = load_model(args.model)
    det = fit_detector("auto", model)
    corr = detector_correspondence(model, det)
    paths = sorted((real_data_dir() / "videos").glob("*.mp4"))
    if args.clips:
        paths = [p for p in paths if p.stem in args.clips]
    video = VideoSettings(end=args.frames) if args.identity_rounds is None else \
        VideoSettings(end=args.frames, identity_rounds=args.identity_rounds)
    init = None
    if args.init:
        from mi_face.nets.inference import Encoder

        encoder = Encoder(args.init)

        def init(observations, camera):
            return encoder.predict(model, camera, observations).codes
    landmarks_only = FitSettings(stages=("landmarks",))
    face = model.face_mask
    rows, identities = [], {}

    def acceleration(posed: list) -> float:
        P = np.stack([p[face] for p in posed])
        return float(np.linalg.norm(P[2:] - 2 * P[1:-1] + P[:-2], axis=-1).mean())

    print("| clip | frames | halves (mm) | two frames fitted alone (mm) | jitter ours / "
          "per-frame (mm) | landmark RMS ours / per-frame (px) | frames/s: landmarks, "
          "+ photometric, fit --each |")
    print("|---|---|---|---|---|---|---|")
    for path in paths:
        clip = open_clip(path)
        t0 = time.perf_counter()
        fit = fit_clip(clip, model, det, video, landmarks_only, progress=lambda m: None,
                       init=init)
        t_land = time.perf_counter() - t0
        t0 = time.perf_counter()
        fit_photo = fit_clip(clip, model, det, video, FitSettings(), progress=lambda m: None,
                             init=init)
        t_photo = time.perf_counter() - t0
        n = len(fit.frames)
        identities[path.stem] = fit.animation.alpha
        # the tracked observations again, for the halves and the per-frame baseline
        from mi_face.detect.track import FaceTracker
        from mi_face.fitting.problem import Observation

        tracker = FaceTracker(det)
        obs, images = [], []
        for frame in clip.frames(0, args.frames, 1, video.max_size):
            f, _ = tracker(frame.image)
            if f is not None:
                obs.append(detected_observation(Observation(
                    frame.image if init else frame.image[:1, :1]), f, corr))
                images.append(frame)
        half = len(obs) // 2
        alphas = []
        for part in (obs[:half], obs[half:]):
            keys = [part[k] for k in _keyframe_picks(len(part), video.keyframes)]
            if init:  # as fit_clip: the encoder over the half, the keyframes' landmarks
                alphas.append(encoder_identity(model, fit.camera, keys, part, init)[0])
            else:
                alphas.append(fit_identity(model, fit.camera, keys,
                                           rounds=video.identity_rounds)[0])
        halves = geometric_error(model, model.shape(alphas[0]), model.shape(alphas[1]))
        # independent per-frame fits: the landmark stage alone on each frame, cold
        singles = []
        for o in obs:
            try:
                singles.append(fit_landmarks_robust(model, fit.camera, o.landmarks,
                                                    o.confidence, 2.0, dense=o.dense))
            except Exception:  # noqa: BLE001 - a frame the baseline cannot fit is left out
                singles.append(None)
        ok = [s for s in singles if s is not None]
        # two frames of different halves: what two frames fitted alone differ by
        first = [s for s in singles[:half] if s is not None]
        second = [s for s in singles[half:] if s is not None]
        pa = [first[k] for k in _keyframe_picks(len(first), video.keyframes)]
        pb = [second[k] for k in _keyframe_picks(len(second), video.keyframes)]
        change = float(np.mean([geometric_error(model, model.shape(a.code.alpha),
                                                model.shape(b.code.alpha))
                                for a in pa for b in pb]))
        single_anim = Animation(np.zeros(len(ok)), np.zeros(model.n_id),
                                np.stack([s.code.delta for s in ok]),
                                np.stack([s.code.rotation for s in ok]),
                                np.stack([s.code.translation for s in ok]))
        single_posed = []
        for k, s in enumerate(ok):
            anim = Animation(single_anim.times, s.code.alpha, single_anim.delta,
                             single_anim.rotation, single_anim.translation)
            single_posed.append(anim.posed(model, k))
        ours_posed = [fit.animation.posed(model, k) for k in range(n)]
        # fit --each's per-frame pipeline on a few frames: detection, landmarks, Opt
        fitter = Fitter(model, fit.camera)
        picks = _keyframe_picks(len(images), args.each_frames)
        t0 = time.perf_counter()
        for k in picks:
            faces = det.detect(images[k].image)
            o = detected_observation(Observation(images[k].image), faces[0], corr)
            fitter.fit([o], FitSettings(), progress=lambda m: None)
        each_fps = len(picks) / (time.perf_counter() - t0)
        row = {"clip": path.stem, "frames": n, "missing": len(fit.missing),
               "identity_halves_mm": halves, "per_frame_identity_mm": change,
               "jitter_mm": acceleration(ours_posed),
               "per_frame_jitter_mm": acceleration(single_posed),
               "landmark_rms_px": float(np.mean(fit.landmark_rms_px)),
               "per_frame_landmark_rms_px": float(np.mean([s.rms_px for s in ok])),
               "fps_landmarks": n / t_land, "fps_photometric": n / t_photo,
               "fps_fit_each": each_fps, "seconds": fit.seconds,
               "seconds_photometric": fit_photo.seconds}
        rows.append(row)
        print(f"| {path.stem} | {n} | {halves:.3f} | {change:.3f} | {row['jitter_mm']:.3f} / "
              f"{row['per_frame_jitter_mm']:.3f} | {row['landmark_rms_px']:.2f} / "
              f"{row['per_frame_landmark_rms_px']:.2f} | {row['fps_landmarks']:.1f}, "
              f"{row['fps_photometric']:.1f}, {each_fps:.2f} |", flush=True)
    names = list(identities)
    between = [geometric_error(model, model.shape(identities[a]), model.shape(identities[b]))
               for i, a in enumerate(names) for b in names[i + 1:]]
    summary = {k: float(np.mean([r[k] for r in rows])) for k in rows[0]
               if isinstance(rows[0][k], float)}
    summary["between_person_mm"] = float(np.mean(between)) if between else None
    summary["between_person_min_mm"] = float(np.min(between)) if between else None
    print(f"\nmean: halves {summary['identity_halves_mm']:.3f} mm, between people "
          f"{summary['between_person_mm']:.3f} mm (min {summary['between_person_min_mm']:.3f})"
          f", jitter {summary['jitter_mm']:.3f} / {summary['per_frame_jitter_mm']:.3f} mm")
    tag = ("" if args.identity_rounds is None else f"_rounds{args.identity_rounds}") + \
        (f"_init-{args.init.stem}" if args.init else "")
    out = args.output / f"video_{args.model}{tag}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"model": args.model, "frames": args.frames,
                               "detector": det.name, "video_settings": video.__dict__,
                               "rows": rows, "summary": summary}, indent=1, default=float))
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
