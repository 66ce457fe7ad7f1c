"""A training corpus of real faces: photos, folders and videos in, framed face crops out.

    build(["photos/", "talk.mp4"], "real_corpus", model="ict", detector=detector("dlib"))

Each face is found (or read from a `NAME.pts` beside its image: 68 iBUG points, 300-W's
markup), framed as the synthetic corpus frames its faces (`data.framing.Framing`: the crop
puts the landmarks where the mean face's sit at the corpus's mean pose) and resampled to
`size` x `size`. The corpus has the synthetic corpus' layout (`data.corpus`: manifest.json
and shards of images, landmarks, confidence, masks) so `mi-face train` reads it as it reads a
rendered one, with these differences: `codes` are NaN (no truth is known: train on the
self-supervised losses alone), `masks` are the landmarks' convex hull (the face, without the
hair and neck the model does not span), and each item records its `source` (file), `frame`
(video frame number, -1 for a photo) and `group` (one number per video: its frames show one
person, for multi-frame losses). Faces whose crop loses more than a quarter of the landmarks
(a face cut off by the photo's edge) or that are smaller than MIN_FACE_PX are left out and
counted (sources left out, with or without a face, are counted in the manifest; after a
resume the sources before it count as they did when first read).

Sources are read in a fixed order, so the same sources give the same corpus; it is written a
shard at a time (atomically) with its progress, and an interrupted build resumes after its last
complete shard. The folder is locked while a build runs.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import ConfigError, ImageError, LandmarkError, OutputError
from ..fileio import atomic_path, atomic_write_text, folder_lock, sigterm_interrupts
from .corpus import FORMAT, shard_path

MIN_FACE_PX = 64
MIN_INSIDE = 0.75  # share of the 68 landmarks a crop must keep
VIDEO_STRIDE = 10  # every tenth frame of a video: neighbouring frames add little


def source_files(paths: list) -> list[Path]:
    """The images and videos of `paths` (files, or folders searched recursively), sorted,
    each once."""
    from .images import IMAGE_SUFFIXES
    from .video import VIDEO_SUFFIXES

    media = IMAGE_SUFFIXES | VIDEO_SUFFIXES
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            out += sorted(q for q in p.rglob("*") if q.is_file() and q.suffix.lower() in media)
        elif p.is_file():
            out.append(p)
        else:
            raise ConfigError(f"{p}: no such file or folder")
    return list(dict.fromkeys(out))


def _faces(path: Path, detector, video_stride: int, progress) -> Iterator[tuple]:
    """(image, landmarks (68, 2), confidence (68,), frame) per face of one source."""
    from .images import read_image_bounded
    from .video import VIDEO_SUFFIXES, open_clip

    if path.suffix.lower() in VIDEO_SUFFIXES:
        from ..detect.track import FaceTracker

        clip = open_clip(path)
        tracker = FaceTracker(detector)
        for frame in clip.frames(stride=video_stride, max_size=1024):
            face, _ = tracker(frame.image)
            if face is not None and face.size >= MIN_FACE_PX:
                yield frame.image, face.landmarks, face.confidence, frame.index
        for p in clip.problems:
            progress(f"{path}: {p}")
        return
    image, scale = read_image_bounded(path, 1024)
    pts_file = path.with_suffix(".pts")
    if pts_file.is_file():
        from .landmarks2d import read_landmarks

        pts, conf = read_landmarks(pts_file)
        yield image, pts * scale, conf, -1
        return
    for face in detector.detect(image):
        if face.size >= MIN_FACE_PX:
            yield image, face.landmarks, face.confidence, -1


def _hull_mask(points: np.ndarray, size: int) -> np.ndarray:
    from PIL import Image, ImageDraw
    from scipy.spatial import ConvexHull

    hull = points[ConvexHull(points).vertices]
    im = Image.new("L", (size, size), 0)
    ImageDraw.Draw(im).polygon([tuple(p) for p in hull], fill=1)
    return np.asarray(im, bool)


def _items(files: list, model, camera: Camera, detector, video_stride: int, progress,
           counts: dict) -> Iterator[tuple]:
    """(source index, face index in it, item dict) of every kept face, in order."""
    from .framing import Framing

    for i, path in enumerate(files):
        k = 0
        try:
            for image, pts, conf, frame in _faces(path, detector, video_stride, progress):
                used = conf > 0
                try:
                    f = Framing.of(model, camera, pts, used)
                except ConfigError:  # fewer than 6 usable landmarks
                    counts["cut_off"] += 1
                    continue
                crop_pts = f.to_net(pts)
                inside = used & (crop_pts >= 0).all(1) & (crop_pts < camera.width).all(1)
                if inside.sum() < MIN_INSIDE * used.sum():
                    counts["cut_off"] += 1
                    continue
                item = {"images": f.crop(image, camera), "landmarks": crop_pts,
                        "confidence": np.where(inside, conf, 0.0),
                        "masks": _hull_mask(crop_pts[inside], camera.width),
                        "source": str(path), "frame": frame, "group": i}
                yield i, k, item
                k += 1
        except (ImageError, LandmarkError, ConfigError) as e:
            counts["unreadable"] += 1
            progress(f"{path}: left out ({e})")
            continue
        if k == 0:
            counts["no_face"] += 1


def build(paths: list, out_dir, model_spec: str = "ict", detector=None, size: int = 240,
          shard_size: int = 32, video_stride: int = VIDEO_STRIDE, progress=print) -> dict:
    """Build (or resume) the corpus of the faces in `paths`; returns its manifest."""
    from ..model.importers import load_model

    if size < 16 or shard_size < 1 or video_stride < 1:
        raise ConfigError("--size must be >= 16, --shard-size and --video-stride >= 1")
    files = source_files(paths)
    if not files:
        raise ConfigError("no images or videos in the given paths")
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise OutputError(f"{root} is a file; a corpus is a folder")
    root.mkdir(parents=True, exist_ok=True)
    settings = {"format": FORMAT, "model": model_spec, "size": size, "fov_y_deg": 25.0,
                "renderer": "photos", "frames": 1, "spp": 0, "seed": 0, "envmaps": False,
                "shard_size": shard_size, "video_stride": video_stride,
                "detector": getattr(detector, "name", None),
                "sources": [str(f) for f in files]}
    with folder_lock(root), sigterm_interrupts():  # SIGTERM stops as Ctrl-C: resumable
        mpath, ppath = root / "manifest.json", root / "progress.json"
        if mpath.is_file():
            old = json.loads(mpath.read_text())
            if {k: old.get(k) for k in settings} != settings:
                raise ConfigError(f"{root} holds a corpus of other sources or settings; "
                                  "choose another folder")
            progress(f"corpus {root}: complete ({old['images']} faces)")
            return old
        state = json.loads(ppath.read_text()) if ppath.is_file() else \
            {"settings": settings, "shards": 0, "source": 0, "skip": 0, "images": 0,
             "counts": {"no_face": 0, "unreadable": 0, "cut_off": 0}}
        if state["settings"] != settings:
            raise ConfigError(f"{root} holds an unfinished corpus of other sources or "
                              "settings; choose another folder")
        if state["shards"]:
            progress(f"corpus {root}: resuming after shard {state['shards'] - 1}")
        model = load_model(model_spec)
        camera = Camera.from_fov(size, size, 25.0)
        counts = state["counts"]
        lay_size = model.layout().size
        pending: list = []
        first = (state["source"], state["skip"])
        items = _items(files[state["source"]:], model, camera, detector, video_stride,
                       progress, counts)
        for i, k, item in items:
            i += first[0]
            if i == first[0] and k < first[1]:
                continue  # in a shard already written
            pending.append((i, k, item))
            if len(pending) == shard_size:
                _write_shard(root, state, pending, lay_size, counts)
                progress(f"  shard {state['shards'] - 1}: {state['images']} faces so far")
                pending = []
        if pending:
            _write_shard(root, state, pending, lay_size, counts)
        if not state["images"]:
            ppath.unlink(missing_ok=True)
            raise LandmarkError(f"no usable face in {len(files)} source(s) ({counts['no_face']} "
                                f"without a face, {counts['unreadable']} unreadable, "
                                f"{counts['cut_off']} cut off)")
        manifest = {**settings, "images": state["images"], "counts": counts}
        atomic_write_text(mpath, json.dumps(manifest, indent=1))
        ppath.unlink(missing_ok=True)
        return manifest


def _write_shard(root: Path, state: dict, pending: list, lay_size: int, counts: dict) -> None:
    """Shard number state["shards"] from the pending items, then the progress that points
    after them (what a resumed build skips)."""
    items = [it for _, _, it in pending]
    with atomic_path(shard_path(root, state["shards"])) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, images=np.stack([it["images"] for it in items]).astype(np.float16),
                     codes=np.full((len(items), lay_size), np.nan, np.float32),
                     landmarks=np.stack([it["landmarks"] for it in items]).astype(np.float32),
                     confidence=np.stack([it["confidence"] for it in items]).astype(np.float32),
                     masks=np.stack([it["masks"] for it in items]),
                     source=np.array([it["source"] for it in items]),
                     frame=np.array([it["frame"] for it in items]),
                     group=np.array([it["group"] for it in items]))
    last_source, last_k = pending[-1][0], pending[-1][1]
    state.update(shards=state["shards"] + 1, images=state["images"] + len(items),
                 source=last_source, skip=last_k + 1, counts=counts)
    atomic_write_text(root / "progress.json", json.dumps(state, indent=1))

