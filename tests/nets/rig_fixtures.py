"""What the StyleRig and PIE tests share: the committed encoder as the reader, the framing
of the generator's faces (as `stylerig.default_framing` measured it), and a corpus made
without the detector."""

from pathlib import Path

import numpy as np
import pytest
import torch

from mi_face.data.framing import Framing
from mi_face.errors import ConfigError

ENCODER = Path(__file__).resolve().parents[2] / "benchmarks" / "results" / \
    "mofa_ict_encoder_mixed_300w.pt"
FRAMING = Framing(2.875, np.array([32.14, 42.32]), np.array([120.0, 120.2]))


def reader_or_skip():
    from mi_face.nets.stylerig import FaceReader

    try:
        return FaceReader.load(ENCODER, FRAMING)
    except ConfigError as e:  # the generator's wheel is not installed
        pytest.skip(str(e))


def tiny_corpus(reader, n: int, seed: int = 0):
    """n prior latents, the reader's codes, and as landmarks the projected landmark vertices
    of those codes (confidence 0 where the model has no vertex for a point)."""
    from mi_face.nets.generator import latents
    from mi_face.nets.stylerig import RigCorpus

    z = latents(n, seed)
    with torch.no_grad():
        codes = reader.read(z).double().numpy()
    model, lay = reader.model, reader.layout
    on = model.landmarks >= 0
    lms = np.zeros((n, 68, 2))
    for b in range(n):
        c = lay.split(codes[b])
        V = model.shape(c.alpha, c.delta)
        lms[b, on] = reader.camera.project_posed(V[model.landmarks[on]], c.rotation,
                                                 c.translation)
    conf = np.broadcast_to(on.astype(np.float32), (n, 68)).copy()
    return RigCorpus(z.numpy(), lms.astype(np.float32), conf, codes, seed, n)
