"""The small corpus that the training tests share, and their run config."""

import pytest

from mi_face.data.corpus import generate
from mi_face.nets.train import TrainConfig


@pytest.fixture(scope="session")
def corpus(tmp_path_factory):
    """Six path-traced faces of the built-in model, 64 x 64 px."""
    d = tmp_path_factory.mktemp("corpus")
    generate(d, 6, "builtin", size=64, spp=4, shard_size=4, progress=lambda m: None)
    return d


def config(corpus, out, **kw) -> TrainConfig:
    """A tiny run on `corpus` (4 steps, a narrow encoder); `kw` override."""
    base = dict(data=str(corpus), val_data=str(corpus), out=str(out), width=8, batch_size=2,
                steps=4, samples=300, checkpoint_every=2, validate_every=4, val_images=2,
                lr=1e-3)
    base.update(kw)
    return TrainConfig(**base)
