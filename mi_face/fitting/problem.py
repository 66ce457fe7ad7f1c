"""What a fit takes and gives: the observations, Opt's weights and parts, and the results of
its solvers (shared by the landmark stage, Gauss-Newton, Adam and the pipeline)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..camera import Camera, pose_to_camera
from ..losses import LossWeights

# Thesis ch. 4.8 (w_photo 0.44, w_reg 0.01, w_beta 0.11, w_delta 0.01), with w_reg divided by
# 255: the thesis' colours are 8-bit values, ours linear [0, 1], and the l2,1 photometric term
# scales linearly with the colour unit. Landmarks are in units of the face's frame
# (`FACE_FRAME_MM` below).
OPT_WEIGHTS = LossWeights(photo=0.44, land=1.0, reg=0.01 / 255.0, beta=0.11, delta=0.01)

# The code parts each phase of Opt changes: its pose-only steps, then its full steps.
OPT_PHASES = {"pose": ("rotation", "translation", "gamma"),
              "all": ("alpha", "delta", "beta", "rotation", "translation", "gamma")}
# Names a user gives Opt's parts by (`--opt-parts`), and the code parts they are.
PART_NAMES = {"identity": ("alpha",), "expression": ("delta",), "albedo": ("beta",),
              "pose": ("rotation", "translation"), "light": ("gamma",)}


def opt_parts(names) -> tuple[str, ...]:
    """Code parts from user names (`PART_NAMES` keys or code part names), in code order."""
    from ..errors import ConfigError

    parts = set()
    for n in names:
        if n in PART_NAMES:
            parts.update(PART_NAMES[n])
        elif n in OPT_PHASES["all"]:
            parts.add(n)
        else:
            raise ConfigError(f"unknown Opt part {n!r}; choose from "
                              f"{', '.join(PART_NAMES)}")
    if not parts:
        raise ConfigError("Opt needs at least one part to change")
    return tuple(p for p in OPT_PHASES["all"] if p in parts)


def part_names(parts) -> tuple[str, ...]:
    """The user names (`PART_NAMES`) of code parts, the inverse of `opt_parts`."""
    return tuple(n for n, ps in PART_NAMES.items() if set(ps) <= set(parts))


# What Opt's full steps change by default: on real photos every shape change Opt made was
# measured to do harm (AFLW2000-3D's 3D landmarks, a person's identity across frames, a real
# scan; docs/notes/2026-12-25-real-faces.md), so the shape stays the landmark stage's and Opt
# fits albedo, pose and light; `--opt-parts` gives it identity and expression back.
DEFAULT_OPT_PARTS = opt_parts(("albedo", "pose", "light"))


OPTIMIZERS = ("gn", "adam")
# What Opt's decoder knows of occlusion (integrators/transfer.py): "off" (backface culling),
# "camera" (+ a ray-cast camera visibility), "shadows" (+ the face's own shadows), "bounce"
# (+ one bounce of the light the face reflects onto itself).
VISIBILITY = ("off", "camera", "shadows", "bounce")


@dataclass(frozen=True)
class OptSettings:
    """Opt, the photometric stage (`fitting.stages.OptStage`): its pose-only steps, then
    `iterations` full steps over `parts`. Frozen and hashable: `pipeline.Fitter` keeps one
    solver per value."""

    pose_iterations: int = 2
    iterations: int = 5
    optimizer: str = "gn"  # "gn" (Gauss-Newton / LM) or "adam" on the same energy
    adam_iterations: int = 200
    samples: int | None = 2000  # face-area vertices per step (None: all)
    weights: LossWeights = OPT_WEIGHTS
    parts: tuple = DEFAULT_OPT_PARTS  # the code parts the full steps change
    visibility: str = "shadows"  # one of VISIBILITY
    # Cauchy weights on the photometric residuals, scale estimated per image (fitting/robust.py)
    robust: bool = True
    # the photometric residuals weighed by each lane's view cosine (losses.foreshortening)
    foreshortening: bool = False
    # Smooth skin-colour detail Opt may add to the albedo: K manifold harmonics of the face
    # area as melanin and blood changes (model.albedo.detail_basis); 0 = the albedo modes
    # only. 24 balances faces with skin detail and without (docs/notes/fitting-log.md).
    albedo_detail: int = 24
    # The scale (px) of the image gradient in the Jacobian (fitting/gauss_newton.py): a
    # Gaussian of 1 px keeps the pixel noise out of J^T J; 0 = the bilinear interpolant's own.
    gradient_sigma_px: float = 1.0

    def __post_init__(self):
        from ..errors import ConfigError

        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(f"optimizer must be 'gn' or 'adam', got {self.optimizer!r}")
        if self.iterations < 0 or self.pose_iterations < 0 or self.adam_iterations < 0:
            raise ConfigError("iteration counts must be >= 0")
        if self.samples is not None and self.samples < 1:
            raise ConfigError(f"Opt's vertex samples per step must be a positive count "
                              f"(or None, --samples 0: all), got {self.samples}")
        object.__setattr__(self, "parts", opt_parts(self.parts))
        if self.visibility not in VISIBILITY:
            raise ConfigError(f"visibility must be one of {', '.join(VISIBILITY)}, got "
                              f"{self.visibility!r}")
        if not 0 <= self.albedo_detail <= 200:
            raise ConfigError(f"the albedo detail modes must be 0..200, got {self.albedo_detail}")
        if not (math.isfinite(self.gradient_sigma_px) and 0 <= self.gradient_sigma_px <= 10):
            raise ConfigError(f"the image gradient's scale must be 0..10 px, got "
                              f"{self.gradient_sigma_px}")


# The width Opt's landmark term counts its pixels in (eq. 4.9 is in image widths): that of
# the view the thesis' and mi_face's 240 px images frame a face in (a vertical field of view of
# 25 degrees, the face's landmarks 600 mm away: 266 mm), in the photo's pixels at the face's
# depth (`landmark_frame_px`). Counted in the photo's own width instead, the same face framed
# in a photo k times as wide weighed its landmarks 1/k^2 as much against the photometric term
# (docs/notes/fitting-log.md, "A face framed in a larger photo").
FACE_FRAME_MM = 2 * 600.0 * math.tan(math.radians(12.5))


def landmark_frame_px(model, camera: Camera, x: np.ndarray, vertices: np.ndarray) -> float:
    """FACE_FRAME_MM in pixels at the depth of the landmark `vertices` (-1: unused) of the
    model's mean shape posed by code x: the unit of Opt's landmark term for this image."""
    c = model.layout().split(x)
    R, t = pose_to_camera(c.rotation, c.translation)
    used = np.asarray(vertices)[np.asarray(vertices) >= 0]
    depth = float((model.mean_shape[used] @ R[2] + t[2]).mean()) if len(used) else t[2]
    # The depth held at 1 mm or more: a face at or behind the camera is the pipeline's
    # plausibility check's to refuse, not this unit's to divide by.
    return camera.fx * FACE_FRAME_MM / max(depth, 1.0)


# The landmark noise a fit assumes for a detector's 68 points (`--landmark-noise 4`): they are
# 2.5-4 px off on path-traced faces (docs/notes/fitting-log.md, "How precise the landmarks
# must be"); the dense points' own noise is calibrated apart (`fitting.dense`).
DETECTED_NOISE_PX = 4.0
# The landmark noise Opt's landmark weight stands for (FitSettings.sigma_px's default): a point
# of noise sigma (a dense point, or one of 68 given as that noisy) enters Opt with confidence
# (OPT_SIGMA_PX / sigma)^2 x its own.
OPT_SIGMA_PX = 2.0


@dataclass(frozen=True)
class DensePoints:
    """A dense detector's points on one face: `uv` (D, 2) px, the model vertex each sits on
    (D,) (-1 where unused, from the model's `detect.correspondence`), and per-point `weight`
    (D,) relative to a point of the detector's noise `sigma_px`."""

    uv: np.ndarray
    vertices: np.ndarray
    weight: np.ndarray
    sigma_px: float

    def confidence_at(self, sigma_px: float) -> np.ndarray:
        """(D,) the weights as confidences of landmarks whose unit noise is `sigma_px`:
        the inverse-variance ratio (sigma_px / self.sigma_px)^2, 0 where unused."""
        return np.where(self.vertices >= 0, self.weight, 0.0) * (sigma_px / self.sigma_px) ** 2


@dataclass(frozen=True)
class Observation:
    """One image to fit: linear RGB (H, W, 3), optional landmarks (68, 2) px + confidences,
    and the model vertex of each landmark (68,), -1 where unused (default: the model's, see
    `landmark_vertices_of`; the pipeline passes the ones with the jaw contour slid); optional
    `dense` points of a dense detector, which both landmark terms use next to the 68.
    `sigma_px`: the noise of the 68 (the pipeline passes `FitSettings.sigma_px`, the noise
    the landmark stage assumed), which weighs them in Opt's landmark term."""

    image: np.ndarray
    landmarks: np.ndarray | None = None
    confidence: np.ndarray | None = None
    landmark_vertices: np.ndarray | None = None
    dense: DensePoints | None = None
    sigma_px: float = OPT_SIGMA_PX

    @property
    def has_landmarks(self) -> bool:
        return self.landmarks is not None and self.confidence is not None


def model_landmark_vertices(model, confidence: np.ndarray) -> np.ndarray:
    """(68,) the model's landmark vertices where the detection has confidence, else -1."""
    return np.where(np.asarray(confidence) > 0, model.landmarks, -1)


def landmark_lanes_args(model, obs: Observation, weights: LossWeights, camera: Camera,
                        x: np.ndarray) -> tuple:
    """What `energy.LaneSampler.draw` takes after the batch size for this observation's
    landmark term at code x: (vertices, uv (1, J, 2), confidence (1, J)), or () without one;
    J is the 68 followed by the dense points, if any, each point's confidence scaled to its
    noise (`OPT_SIGMA_PX`) and to the face's frame: the energy divides the pixels by the
    image's width, the confidence turns that into `landmark_frame_px`'s, so that a photo's
    framing of the face does not change the fit."""
    if not (weights.land and obs.has_landmarks):
        return ()
    vertices, uv = landmark_vertices_of(model, obs), obs.landmarks
    frame = (camera.width / landmark_frame_px(model, camera, x, vertices)) ** 2
    conf = np.asarray(obs.confidence) * (OPT_SIGMA_PX / obs.sigma_px) ** 2
    if obs.dense is not None:
        vertices = np.concatenate([vertices, obs.dense.vertices])
        uv = np.concatenate([uv, obs.dense.uv])
        conf = np.concatenate([conf, obs.dense.confidence_at(OPT_SIGMA_PX)])
    return (vertices, uv[None], frame * conf[None])


def landmark_vertices_of(model, obs: Observation) -> np.ndarray | None:
    """The vertices the landmark term of `obs` uses: its own (the landmark stage's, with the
    contour slid) or the model's; None for an observation without landmarks."""
    if not obs.has_landmarks:
        return None
    if obs.landmark_vertices is not None:
        return obs.landmark_vertices
    return model_landmark_vertices(model, obs.confidence)


@dataclass
class StepLog:
    energy: float
    lam: float
    accepted: bool
    seconds: float


@dataclass
class OptResult:
    x: np.ndarray
    energies: list = field(default_factory=list)
    steps: list = field(default_factory=list)
    seconds: float = 0.0
