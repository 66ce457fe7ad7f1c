"""The real-face benchmark (`mi-face bench real`): what the fit gets from real photos.

Three studies on the real data of `../shared/data/real/` (its README says what each can and
cannot measure; none of it is copied into the project):

- detectors (`faces300w/`, in-the-wild photos with 300-W's 68-point markup): per detector the
  NME of its 68 points (mean point error over the distance of the outer eye corners, points
  37 and 46, 300-W's measure), the share of faces found and the seconds per photo;
- landmarks in 3D (`aflw2000/`, AFLW2000-3D's `pt3d_68`, itself a 3DMM fit): per stage the NME
  of the fit's projected 68 landmarks (over the box of the true 68, sqrt(w h), AFLW2000's
  measure) and the NME of the model's 51 inner landmark vertices in 3D against `pt3d_68` after
  a similarity alignment (the jaw's 17 are left out of 3D: they are contour points, whose
  vertices differ between models); the mean face is the 3D baseline;
- identity consistency (`videos/`, frames spread over each clip, and `multiview/`, photo sets
  of one person; no 3D truth): each frame fitted alone, its identity shape the fit with the
  expression set to zero; per stage the mean distance between identities of one person
  (within), of different people (between), their ratio, rank-1 identification (whether each
  frame's nearest other frame shows the same person) and the between-person distance against
  the model's own population (random identities of its prior). A consistent answer can still
  be wrong; the ratio is reported with how well the shapes tell people apart, never alone.

Every stage also reports the share of cases it makes worse than the stage before (AFLW: the
3D error of an image; identity: a person's within-to-between ratio). Distances between shapes
are `metrics.geometric_error` (mm over the face area after a similarity alignment).
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from ..camera import Camera
from ..errors import ConfigError, MiFaceError
from ..fileio import atomic_write_text
from ..metrics import geometric_error

OUTER_EYE_CORNERS = (36, 45)  # iBUG points 37 and 46 (1-based)
INNER = np.arange(17, 68)  # the 51 landmarks off the jaw contour
# How many items each study takes; --quick for CI, the default for the recorded results.
FULL = {"faces300w": None, "aflw2000": None, "videos": 6, "clips": None, "multiview": None}
QUICK = {"faces300w": 8, "aflw2000": 3, "videos": 2, "clips": 3, "multiview": 1}
POPULATION = 40  # random identities of the model's prior: its population spread


def real_data_dir() -> Path:
    """`../shared/data/real` (or `$MI_FACE_DATA/real`), else one ConfigError."""
    from ..resources import shared_data_dir

    root = shared_data_dir()
    if root is None or not (root / "real").is_dir():
        raise ConfigError("the real-face benchmark reads ../shared/data/real (set "
                          "MI_FACE_DATA to the shared data folder)")
    return root / "real"


# -- detectors on 300-W -----------------------------------------------------------------------
def read_300w_points(path: Path) -> np.ndarray:
    """(68, 2) points of a 300-W markup file (68 lines `x y`, pixel origin 1) in mi_face's
    continuous pixel coordinates (pixel centres at +0.5)."""
    from ..data.landmarks2d import read_landmarks

    pts = read_landmarks(path)[0]
    if pts.shape != (68, 2):
        raise MiFaceError(f"{path}: expected 68 points, got {pts.shape}")
    return pts


def nearest_face(faces: list, truth: np.ndarray):
    """The detected face whose 68 points lie nearest the true ones (None for no face)."""
    if not faces:
        return None
    return min(faces, key=lambda f: np.linalg.norm(f.landmarks - truth, axis=1).mean())


def eye_nme(points: np.ndarray, truth: np.ndarray) -> float:
    """300-W's NME: mean point error over the outer eye corners' distance."""
    a, b = OUTER_EYE_CORNERS
    return float(np.linalg.norm(points - truth, axis=1).mean()
                 / np.linalg.norm(truth[a] - truth[b]))


def box_nme(points: np.ndarray, truth: np.ndarray) -> float:
    """AFLW2000's NME: mean point error over sqrt(w h) of the true points' box."""
    w, h = truth.max(0) - truth.min(0)
    return float(np.linalg.norm(points - truth, axis=1).mean() / np.sqrt(w * h))


def detector_study(files: list[Path], names: list[str], progress) -> dict:
    """Per detector: NME (mean and median over the faces found), found share, s per photo."""
    from ..data.images import read_image
    from ..detect import detector

    out = {}
    for name in names:
        det = detector(name)
        nme, found, seconds = [], 0, []
        for path in files:
            truth = read_300w_points(path.with_suffix(".pts"))
            image = read_image(path)
            t0 = time.perf_counter()
            face = nearest_face(det.detect(image), truth)
            seconds.append(time.perf_counter() - t0)
            # a face counts as found when its points are near the true face at all
            if face is not None and eye_nme(face.landmarks, truth) < 0.5:
                found += 1
                nme.append(eye_nme(face.landmarks, truth))
        out[name] = {"photos": len(files), "found": found / len(files),
                     "nme_mean": float(np.mean(nme)) if nme else None,
                     "nme_median": float(np.median(nme)) if nme else None,
                     "seconds_per_photo": float(np.median(seconds))}
        progress(f"  {name}: NME {_pct(out[name]['nme_mean'])}, found "
                 f"{out[name]['found']:.0%} of {len(files)}")
    return out


# -- fitting real photos ----------------------------------------------------------------------
class PhotoFitter:
    """Detect and fit one photo (or frame) at a time, a `fitting.Fitter` kept per camera."""

    def __init__(self, model, settings, detector, init=None):
        from ..fitting.inputs import detector_correspondence

        self.model, self.settings, self.detector, self.init = model, settings, detector, init
        self.correspondence = detector_correspondence(model, detector)
        self._fitters: dict = {}

    def fit(self, image: np.ndarray, near: np.ndarray | None = None):
        """(FitResult, Observation, Camera) of the face nearest the points `near` (68, 2), or
        the largest; a MiFaceError when no face is found or the fit refuses it."""
        from ..fitting import Fitter, Observation
        from ..fitting.inputs import DEFAULT_FOV_DEG, MIN_FACE_PX, detected_observation

        H, W = image.shape[:2]
        camera = Camera.from_fov(W, H, DEFAULT_FOV_DEG)
        faces = [f for f in self.detector.detect(image) if f.size >= MIN_FACE_PX]
        face = nearest_face(faces, near) if near is not None else (faces[0] if faces else None)
        if face is None:
            raise MiFaceError("no face found")
        obs = detected_observation(Observation(image), face, self.correspondence)
        start = None
        if self.init is not None:  # an encoder's prediction starts the fit (snapshot "init")
            from ..nets.inference import predict_start

            start = predict_start(self.init, self.model, camera, [obs])
            if start.model is not self.model:
                raise ConfigError("bench real --init takes MoFA encoders (a multi-level or "
                                  "FML network changes the model per photo)")
        if camera not in self._fitters:
            self._fitters[camera] = Fitter(self.model, camera)
        result = self._fitters[camera].fit([obs], self.settings, progress=lambda m: None,
                                           init=None if start is None else start.codes)
        return result, obs, camera


def stage_landmarks_2d(model, camera: Camera, x: np.ndarray, V: np.ndarray,
                       detected: np.ndarray) -> np.ndarray:
    """(68, 2) the fit's landmarks in the image: the model's landmark vertices of V under x's
    pose, the jaw slid to the detector's 68 points (as the landmark stage slides it)."""
    from ..fitting.landmark_init import contour_landmark_vertices

    code = model.layout().split(x)
    ids = contour_landmark_vertices(model, camera, code, detected, np.ones(68))
    ids = np.where(ids >= 0, ids, model.landmarks)
    return camera.project_posed(V[ids], code.rotation, code.translation)


def aflw_points(path: Path) -> np.ndarray:
    """(68, 3) `pt3d_68` of an AFLW2000-3D .mat in a right-handed frame with y up (x right, z
    toward the camera, as the model frame of a frontal face), pixel units."""
    from scipy.io import loadmat

    p = np.asarray(loadmat(str(path))["pt3d_68"], np.float64)
    if p.shape != (3, 68):
        raise MiFaceError(f"{path}: pt3d_68 has shape {p.shape}, expected (3, 68)")
    # image x right, y down, z toward the camera (left-handed): flip y
    return np.stack([p[0] - 0.5, -(p[1] - 0.5), p[2]], 1)


def aligned_nme(points: np.ndarray, truth: np.ndarray, box: np.ndarray) -> float:
    """Mean 3D distance of `points` moved onto `truth` by the best similarity, over sqrt(w h)
    of the 2D `box` points."""
    from ..geometry import align

    w, h = box.max(0) - box.min(0)
    return float(np.linalg.norm(align(points, truth) - truth, axis=1).mean() / np.sqrt(w * h))


def aflw_study(photo_fitter: PhotoFitter, files: list[Path], progress) -> dict:
    """Per image and stage: 2D NME of the fitted 68 and 3D NME of the 51 inner landmark
    vertices (the module docstring); the mean face is the 3D baseline."""
    from ..data.images import read_image

    model = photo_fitter.model
    inner = INNER[model.landmarks[INNER] >= 0]  # a model may leave some undefined
    ids = model.landmarks[inner]
    mean = model.mean_shape.astype(np.float64)
    rows = []
    for path in files:
        truth = aflw_points(path.with_suffix(".mat"))
        truth_2d = np.stack([truth[:, 0], -truth[:, 1]], 1)
        row = {"image": path.stem, "stages": {"mean face": {
            "nme_3d": aligned_nme(mean[ids], truth[inner], truth_2d)}}}
        try:
            result, obs, camera = photo_fitter.fit(read_image(path), near=truth_2d)
        except MiFaceError as e:
            row["refused"] = str(e)
            rows.append(row)
            progress(f"  {path.stem}: not fitted: {e}")
            continue
        for stage, (X, Vs, _) in result.snapshots.items():
            uv = stage_landmarks_2d(model, camera, X[0], Vs[0], obs.landmarks)
            row["stages"][stage] = {"nme_2d": box_nme(uv, truth_2d),
                                    "nme_3d": aligned_nme(Vs[0][ids], truth[inner], truth_2d)}
        rows.append(row)
        progress(f"  {path.stem}: 3D NME " + ", ".join(
            f"{k} {_pct(v['nme_3d'])}" for k, v in row["stages"].items()))
    return {"rows": rows, "summary": _aflw_summary(rows)}


def _aflw_summary(rows: list) -> dict:
    fitted = [r for r in rows if "refused" not in r]
    out, before = {}, None
    stages = list(fitted[0]["stages"]) if fitted else []
    for stage in stages:
        n3 = np.array([r["stages"][stage]["nme_3d"] for r in fitted])
        s = {"nme_3d": float(n3.mean()), "images": len(fitted), "refused": len(rows) - len(fitted)}
        if stage != "mean face":
            s["nme_2d"] = float(np.mean([r["stages"][stage]["nme_2d"] for r in fitted]))
        if before is not None:
            prev = np.array([r["stages"][before]["nme_3d"] for r in fitted])
            s["worse_than_before"] = float(np.mean(n3 > prev))
        out[stage] = s
        before = stage
    return out


# -- identity consistency ---------------------------------------------------------------------
def video_frames(path: Path, count: int, max_size: int = 1024) -> list[np.ndarray]:
    """`count` frames spread evenly over a video (not its first or last), linear RGB."""
    try:
        import cv2
    except ImportError:
        raise ConfigError("reading videos needs OpenCV, which the dense detector brings: "
                          "pip install 'mi_face[dense]'") from None
    from ..data.color import encoded_to_linear
    from ..data.images import area_resize

    cap = cv2.VideoCapture(str(path))
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    if n < 1:
        raise MiFaceError(f"{path}: cannot read its frames")
    frames = []
    for k in np.linspace(0, n - 1, count + 2)[1:-1].round().astype(int):
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(k))
        ok, bgr = cap.read()
        if not ok:
            continue
        img = encoded_to_linear(np.ascontiguousarray(bgr[..., ::-1])).astype(np.float32)
        H, W = img.shape[:2]
        if max(H, W) > max_size:
            s = max_size / max(H, W)
            img = area_resize(img, round(W * s), round(H * s))
        frames.append(img)
    cap.release()
    return frames


def identity_people(real: Path, take: dict) -> dict[str, list]:
    """person -> a list of callables giving its images: frames of each clip, photos of each
    photo set."""
    from ..data.images import read_image

    people = {}
    clips = sorted((real / "videos").glob("*.mp4"))[:take["clips"]]
    for clip in clips:
        people[clip.stem] = lambda clip=clip: video_frames(clip, take["videos"])
    sets = sorted(p for p in (real / "multiview").iterdir() if p.is_dir())[:take["multiview"]]
    for folder in sets:
        photos = sorted(folder.glob("*.jpg"))
        people[folder.name] = lambda photos=photos: [read_image(p) for p in photos]
    return people


def identity_study(photo_fitter: PhotoFitter, people: dict, progress) -> dict:
    """Per stage: within- and between-person identity distances, their ratio, rank-1
    identification, the between-person distance against the model's population spread, and
    the share of people whose within-to-between ratio the stage makes worse."""
    model = photo_fitter.model
    lay = model.layout()
    shapes: dict[str, list] = {}  # stage -> [(person, identity shape)]
    counts = {}
    for person, images in people.items():
        fitted = 0
        for image in images():
            try:
                result, _, _ = photo_fitter.fit(image)
            except MiFaceError:
                continue
            fitted += 1
            for stage, (X, _, _) in result.snapshots.items():
                alpha = lay.split(X[0]).alpha
                shapes.setdefault(stage, []).append(
                    (person, model.shape(alpha, np.zeros(model.n_exp))))
        counts[person] = fitted
        progress(f"  {person}: {fitted} image(s) fitted")
    rng = np.random.default_rng(0)
    population = [model.shape(rng.standard_normal(model.n_id), np.zeros(model.n_exp))
                  for _ in range(POPULATION)]
    spread = float(np.mean([geometric_error(model, a, b)
                            for i, a in enumerate(population) for b in population[i + 1:]]))
    summary, before = {}, None
    for stage, items in shapes.items():
        summary[stage] = _consistency(model, items, spread)
        if before is not None:
            prev, now = summary[before]["per_person"], summary[stage]["per_person"]
            both = [p for p in now if p in prev and now[p] is not None and prev[p] is not None]
            summary[stage]["worse_than_before"] = float(np.mean(
                [now[p] > prev[p] for p in both])) if both else None
        before = stage
    return {"people": counts, "population_mm": spread, "summary": summary}


def _consistency(model, items: list, population_mm: float) -> dict:
    """The measures of `identity_study` over (person, shape) items."""
    n = len(items)
    D = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            D[i, j] = D[j, i] = geometric_error(model, items[i][1], items[j][1])
    who = np.array([p for p, _ in items])
    same = who[:, None] == who[None, :]
    off = ~np.eye(n, dtype=bool)
    within, between = D[same & off], D[~same]
    per_person = {}
    for p in dict.fromkeys(who):
        m = who == p
        w = D[np.ix_(m, m)][~np.eye(m.sum(), dtype=bool)]
        b = D[np.ix_(m, ~m)]
        per_person[p] = float(w.mean() / b.mean()) if w.size and b.size and b.mean() > 0 \
            else None
    nearest = np.where(off, D, np.inf).argmin(1)
    has_peer = (same & off).any(1)
    w_mm = float(within.mean()) if within.size else None
    b_mm = float(between.mean()) if between.size else None
    return {"within_mm": w_mm, "between_mm": b_mm,
            "ratio": w_mm / b_mm if w_mm is not None and b_mm else None,
            "rank1": float(np.mean(same[np.arange(n), nearest][has_peer]))
            if has_peer.any() else None,
            "between_to_population": b_mm / population_mm if b_mm is not None else None,
            "per_person": per_person}


# -- the whole benchmark ----------------------------------------------------------------------
STUDIES = ("detectors", "aflw2000", "identity")


def run(model, settings, detector_name: str = "auto", quick: bool = False,
        detectors: tuple = ("dlib", "mediapipe"), progress=print,
        out: Path | None = None, studies: tuple = STUDIES, init=None) -> dict:
    """The `studies` (the module docstring); the result is written to `out` (JSON) when
    given, atomically. `init`: a MoFA encoder checkpoint whose prediction starts every fit
    (the stage tables gain its own row, "init")."""
    from ..detect import available
    from ..fitting.inputs import fit_detector

    bad = [s for s in studies if s not in STUDIES]
    if bad or not studies:
        raise ConfigError(f"unknown studies {bad or studies}; choose from {', '.join(STUDIES)}")
    real = real_data_dir()
    take = QUICK if quick else FULL
    t0 = time.perf_counter()
    result = {"model": model.name, "quick": quick, "settings": dataclasses.asdict(settings),
              "init": None if init is None else str(init)}
    if "detectors" in studies:
        photos = sorted((real / "faces300w").glob("*.jpg"))[:take["faces300w"]]
        installed = [d for d in detectors if d in available()]
        progress(f"detectors on {len(photos)} 300-W photos")
        result["detectors"] = detector_study(photos, installed, progress)
    det = fit_detector(detector_name, model)
    result["detector"] = det.name
    photo_fitter = PhotoFitter(model, settings, det, init)
    if "aflw2000" in studies:
        files = sorted((real / "aflw2000").glob("*.jpg"))[:take["aflw2000"]]
        progress(f"{model.name}, {det.name}: {len(files)} AFLW2000-3D photos")
        result["aflw2000"] = aflw_study(photo_fitter, files, progress)
    if "identity" in studies:
        people = identity_people(real, take)
        progress(f"{model.name}, {det.name}: identity over {len(people)} people")
        result["identity"] = identity_study(photo_fitter, people, progress)
    result["seconds"] = time.perf_counter() - t0
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out, json.dumps(result, indent=1))
    return result


def _pct(v) -> str:
    return "-" if v is None else f"{100 * v:.2f} %"


def _mm(v) -> str:
    return "-" if v is None else f"{v:.3f}"


def table(result: dict) -> str:
    """The benchmark's tables (markdown), one per study it ran."""
    lines = []
    if result.get("detectors"):
        lines += ["| detector | NME (300-W) | median | found | s / photo |",
                  "|---|---|---|---|---|"]
        for name, d in result["detectors"].items():
            lines.append(f"| {name} | {_pct(d['nme_mean'])} | {_pct(d['nme_median'])} | "
                         f"{d['found']:.0%} of {d['photos']} | {d['seconds_per_photo']:.2f} |")
        lines.append("")
    lines += ["| stage | 2D NME (68) | 3D NME (51 inner) | worse than before |",
              "|---|---|---|---|"]
    for stage, s in result.get("aflw2000", {"summary": {}})["summary"].items():
        worse = s.get("worse_than_before")
        lines.append(f"| {stage} | {_pct(s.get('nme_2d'))} | {_pct(s['nme_3d'])} | "
                     f"{'-' if worse is None else f'{worse:.0%}'} |")
    ident = result.get("identity", {"summary": {}})
    lines += ["", "| stage | within (mm) | between (mm) | ratio | rank-1 | between / "
              "population | worse than before |", "|---|---|---|---|---|---|---|"]
    for stage, s in ident["summary"].items():
        worse = s.get("worse_than_before")
        lines.append(f"| {stage} | {_mm(s['within_mm'])} | {_mm(s['between_mm'])} | "
                     f"{_mm(s['ratio'])} | {_pct(s['rank1'])} | "
                     f"{_mm(s['between_to_population'])} | "
                     f"{'-' if worse is None else f'{worse:.0%}'} |")
    return "\n".join(lines)
