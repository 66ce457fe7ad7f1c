"""Length units of imported models: detected from the mesh extent, converted to millimetres."""

from __future__ import annotations

import numpy as np

from ..errors import ModelFileError

TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0, "um": 1e-3}
# A face mask is ~150 mm wide, a head with neck up to ~400 mm tall: one decade, so exactly one
# unit of TO_MM puts the largest extent inside it.
PLAUSIBLE_EXTENT_MM = (60.0, 600.0)


def detect_units(points: np.ndarray, what: str = "mesh") -> str:
    """The unit in which `points` (N, 3) give a face-sized extent; ModelFileError otherwise."""
    extent = float(np.max(np.ptp(np.asarray(points, dtype=np.float64), axis=0)))
    lo, hi = PLAUSIBLE_EXTENT_MM
    for unit, scale in TO_MM.items():
        if lo <= extent * scale < hi:
            return unit
    raise ModelFileError(f"{what}: largest extent {extent:g} fits no unit (mm, cm, m, um) for a "
                         f"face of {lo:g}-{hi:g} mm; pass the unit explicitly (--units)")


def scale_to_mm(points: np.ndarray, units: str | None, what: str = "mesh") -> tuple[float, str]:
    """(factor, unit): multiply by factor to get mm. `units` None means detect."""
    if units is None:
        units = detect_units(points, what)
    if units not in TO_MM:
        raise ModelFileError(f"unknown unit {units!r}; choose one of {', '.join(TO_MM)}")
    return TO_MM[units], units
