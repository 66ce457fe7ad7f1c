"""`mi-face fit` end to end on a real photo with given landmarks (validation/real_photo)."""

import json
from pathlib import Path

import numpy as np
import pytest

from mi_face.cli import main

skimage_data = pytest.importorskip("skimage.data", reason="scikit-image (dev extra) "
                                   "ships the public-domain astronaut photo")
PTS = Path(__file__).parents[2] / "mi_face" / "data" / "astronaut.pts"


def test_fit_real_photo(tmp_path, capsys):
    from PIL import Image

    from mi_face.data.images import read_image
    from mi_face.data.landmarks2d import read_landmarks

    photo = tmp_path / "astronaut.png"
    Image.fromarray(skimage_data.astronaut()).save(photo)
    rc = main(["fit", str(photo), "--landmarks", str(PTS), "--iterations", "3",
               "--refine-iterations", "20", "--samples", "1000", "-o", str(tmp_path / "out"),
               "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    log = {e["stage"]: e for e in summary["log"]}
    # dlib's points and the model's landmark vertices agree to a few pixels (512 px photo).
    assert log["landmarks"]["landmark_rms_px"][0] < 3.0
    energies = log["opt"]["energies"]
    assert energies[-1] < 0.7 * energies[0]
    # The fitted face covers the inner face of the photo, and explains its colours much better
    # than the landmark fit alone (mean albedo, ambient light) on the pixels both cover.
    assert main(["fit", str(photo), "--landmarks", str(PTS), "--stages", "landmarks",
                 "-o", str(tmp_path / "lm")]) == 0
    img = read_image(photo)
    fitted, start = (read_image(tmp_path / d / "astronaut_raster.exr") for d in ("out", "lm"))
    mask = (fitted.sum(-1) > 0) & (start.sum(-1) > 0)
    inner = read_landmarks(PTS)[0][17:].astype(int)  # brows, eyes, nose, mouth
    assert mask[inner[:, 1], inner[:, 0]].mean() > 0.95
    err = [np.linalg.norm(r - img, axis=-1)[mask].mean() for r in (fitted, start)]
    assert err[0] < 0.7 * err[1], err
