"""The semantic code vector of thesis eq. 4.1 and its one layout per model.

    x = (alpha, delta, beta, rotation, translation, gamma)

- alpha (n_id), delta (n_exp), beta (n_alb): coefficients of the sigma-scaled identity,
  expression and albedo bases, so a value of 1 is one prior standard deviation.
- rotation (3): Euler angles (pitch, yaw, roll) in radians, R = Rz(roll) Ry(yaw) Rx(pitch), in
  the model frame (see `mi_face.geometry`). Euler angles are what MoFA and Deep3DFaceRecon
  regress; they have no gimbal problem inside the face's range of poses (|yaw| < 90 deg).
- translation (3): millimetres in the OpenCV camera frame. A model point v lands at
  v_cam = MODEL_TO_OPENCV @ (R v) + t.
- gamma (27): MoFA's shading coefficients in the *view frame* (x right, y up, z towards the
  camera), channel-major: gamma[c * 9 + b] multiplies SH basis function b of colour channel c, and
  the shaded radiance is c_i = r_i * sum_b gamma_b Y_b(R n_i) (docs/conventions.md; conversion
  to radiance SH in `mi_face.lighting`).

Codes on disk are JSON with named parts, never bare vectors.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from .errors import CodeError
from .fileio import atomic_write_text

SH_COEFFS = 9
Y00 = 0.282095
# gamma_00 for which a uniform environment of unit radiance shades to the albedo itself.
UNIT_AMBIENT = 1.0 / Y00
DEFAULT_DISTANCE_MM = 600.0

MAX_SIGMA = 10.0  # coefficients beyond this many prior standard deviations are refused


@dataclass
class Code:
    """One face's (or a batch's: leading axes) code split into its named parts."""

    alpha: np.ndarray
    delta: np.ndarray
    beta: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    translation: np.ndarray = field(default_factory=lambda: np.array([0, 0, DEFAULT_DISTANCE_MM]))
    gamma: np.ndarray = field(default_factory=lambda: default_gamma())

    def copy(self) -> Code:
        return Code(**{f.name: np.array(getattr(self, f.name), dtype=np.float64, copy=True)
                       for f in fields(self)})


def default_gamma(ambient: float = UNIT_AMBIENT) -> np.ndarray:
    """(3, 9) gamma of a uniform white environment; `UNIT_AMBIENT` shades to the albedo."""
    g = np.zeros((3, SH_COEFFS))
    g[:, 0] = ambient
    return g


PARTS = ("alpha", "delta", "beta", "rotation", "translation", "gamma")


@dataclass(frozen=True)
class CodeLayout:
    """Sizes and offsets of the code parts; ``CodeLayout(80, 64, 80).size == 257``."""

    n_id: int
    n_exp: int
    n_alb: int

    def sizes(self) -> dict[str, int]:
        return {"alpha": self.n_id, "delta": self.n_exp, "beta": self.n_alb,
                "rotation": 3, "translation": 3, "gamma": 3 * SH_COEFFS}

    @property
    def size(self) -> int:
        return sum(self.sizes().values())

    def slices(self) -> dict[str, slice]:
        out, start = {}, 0
        for name, n in self.sizes().items():
            out[name] = slice(start, start + n)
            start += n
        return out

    def split(self, x: np.ndarray) -> Code:
        """Vector(s) (..., size) -> Code; gamma becomes (..., 3, 9)."""
        x = np.asarray(x, dtype=np.float64)
        if x.shape[-1:] != (self.size,):
            raise CodeError(f"code vector has {x.shape[-1] if x.ndim else 0} values; this "
                            f"layout ({self.n_id}/{self.n_exp}/{self.n_alb}) needs {self.size}")
        parts = {k: x[..., s] for k, s in self.slices().items()}
        parts["gamma"] = parts["gamma"].reshape(x.shape[:-1] + (3, SH_COEFFS))
        return Code(**parts)

    def join(self, code: Code) -> np.ndarray:
        """Code -> vector(s) (..., size); checks every part's size."""
        sizes = self.sizes()
        chunks = []
        lead = np.shape(code.alpha)[:-1]
        for name in PARTS:
            v = np.asarray(getattr(code, name), dtype=np.float64)
            v = v.reshape(v.shape[: len(lead)] + (-1,))
            if v.shape[-1] != sizes[name]:
                raise CodeError(f"code part {name} has {v.shape[-1]} values, expected "
                                f"{sizes[name]}")
            chunks.append(np.broadcast_to(v, lead + (sizes[name],)))
        return np.concatenate(chunks, axis=-1)

    def default(self, distance_mm: float = DEFAULT_DISTANCE_MM,
                ambient: float = UNIT_AMBIENT) -> Code:
        """The mean face, frontal, `distance_mm` in front of the camera, under uniform light."""
        return Code(alpha=np.zeros(self.n_id), delta=np.zeros(self.n_exp),
                    beta=np.zeros(self.n_alb), rotation=np.zeros(3),
                    translation=np.array([0.0, 0.0, distance_mm]), gamma=default_gamma(ambient))

    def validate(self, code: Code) -> Code:
        """Check sizes and finiteness; returns the code with float64 parts."""
        x = self.join(code)
        if not np.all(np.isfinite(x)):
            bad = [k for k, s in self.slices().items() if not np.all(np.isfinite(x[..., s]))]
            raise CodeError(f"code holds NaN or inf in {', '.join(bad)}")
        return self.split(x)

    def check_plausible(self, code: Code, max_sigma: float = MAX_SIGMA,
                        parts=("alpha", "delta", "beta")) -> Code:
        """`validate`, and refuse coefficients of `parts` beyond `max_sigma` prior standard
        deviations (a face no prior would produce: a typo or a corrupt code, not a person)."""
        code = self.validate(code)
        for part in parts:
            v = np.asarray(getattr(code, part))
            if v.size and np.abs(v).max() > max_sigma:
                raise CodeError(f"code {part} reaches {np.abs(v).max():.3g} prior standard "
                                f"deviations (at most {max_sigma:g} are plausible)")
        return code

    # -- files --------------------------------------------------------------------------
    def to_dict(self, code: Code) -> dict:
        code = self.validate(code)
        return {"format": "mi_face.code", "version": 1,
                "layout": {"n_id": self.n_id, "n_exp": self.n_exp, "n_alb": self.n_alb},
                **{name: np.asarray(getattr(code, name)).tolist() for name in PARTS}}

    def from_dict(self, d: dict) -> Code:
        if not isinstance(d, dict) or d.get("format") != "mi_face.code":
            raise CodeError("not an mi_face code file (missing 'format': 'mi_face.code')")
        missing = [k for k in PARTS if k not in d]
        if missing:
            raise CodeError(f"code file lacks {', '.join(missing)}")
        try:
            parts = {k: np.asarray(d[k], dtype=np.float64) for k in PARTS}
        except (TypeError, ValueError) as e:
            raise CodeError(f"code file holds a non-numeric value: {e}") from None
        return self.validate(Code(**parts))

    def save(self, code: Code, path: str | os.PathLike) -> None:
        atomic_write_text(path, json.dumps(self.to_dict(code), indent=1))

    def load(self, path: str | os.PathLike) -> Code:
        try:
            d = json.loads(Path(path).read_text())
        except FileNotFoundError:
            raise CodeError(f"{path}: no such code file") from None
        except (OSError, ValueError) as e:
            raise CodeError(f"{path}: not readable JSON ({e})") from None
        try:
            return self.from_dict(d)
        except CodeError as e:
            raise CodeError(f"{path}: {e}") from None

