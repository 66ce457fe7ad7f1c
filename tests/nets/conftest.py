"""The small corpus that the training tests share, and their run config."""

import pytest

from mi_face.data.corpus import generate
from mi_face.nets.train import TrainConfig, load_checkpoint, train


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


def killed_and_resumed(cfg: TrainConfig) -> dict:
    """Train `cfg`, killed in step 3 (after it is logged, before its checkpoint at step 4),
    then resumed to the end; the final checkpoint."""
    def killed_in_step_3(message):
        if "step 3/" in message:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train(cfg, progress=killed_in_step_3)
    train(cfg, resume=True, progress=lambda m: None)
    return load_checkpoint(f"{cfg.out}/checkpoint.pt")


def assert_replayed(a: dict, b: dict, lr: float = 1e-3) -> None:
    """Two runs' network weights (checkpoint dicts) agree as a replay of the same steps does:
    up to rounding, which Adam turns into parts of a step of rate `lr` where a gradient is
    about zero (learned bases, layers behind zero-initialised heads). A replay of other
    batches would leave most entries whole steps apart; here under 1 % of them may differ by
    a third of a step, none by two."""
    for k, v in a["encoder"].items():
        if v.is_floating_point():
            diff = (v - b["encoder"][k]).abs()
            assert diff.max() < 2 * lr and (diff > lr / 3).float().mean() < 1e-2, k
