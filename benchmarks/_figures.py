"""Not a benchmark: how the benchmarks that draw learned modes write their pictures."""

from __future__ import annotations

import io
from pathlib import Path


def save_png(fig, path: Path) -> None:
    """Write a matplotlib figure atomically as a 64-colour palette PNG (a tenth of the size of
    the full-colour one, the same picture) and close it."""
    import matplotlib.pyplot as plt
    from PIL import Image

    from mi_face.fileio import atomic_path

    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    with atomic_path(path) as tmp:
        Image.open(buf).convert("RGB").quantize(64).save(tmp, format="png")
