"""The face generator: DCGAN's layout, the published weights' names, and (when the wheel is
installed) its samples."""

import numpy as np
import pytest
import torch

from mi_face.errors import ConfigError
from mi_face.nets.generator import FaceGenerator, latents, load_generator, sample, to_linear

# the keys and shapes of gan_face_generate 1.1.1's netG_state_dict (weights.tar)
PUBLISHED = {"main.0.weight": (100, 512, 4, 4), "main.3.weight": (512, 256, 4, 4),
             "main.6.weight": (256, 128, 4, 4), "main.9.weight": (128, 64, 4, 4),
             "main.12.weight": (64, 3, 4, 4), "main.10.running_var": (64,)}


def test_layout_and_shapes():
    net = FaceGenerator().eval()
    state = net.state_dict()
    for key, shape in PUBLISHED.items():
        assert tuple(state[key].shape) == shape
    with torch.no_grad():
        out = net(latents(3, seed=1))
    assert out.shape == (3, 3, 64, 64) and out.abs().max() <= 1
    np.testing.assert_array_equal(latents(2, 5), latents(2, 5))
    img = to_linear(torch.tensor([[[[-1.0]], [[0.0]], [[1.0]]]]))
    np.testing.assert_allclose(img[0, 0, 0], [0.0, 0.2140, 1.0], atol=1e-3)  # sRGB 0.5


def test_bad_weight_files(tmp_path):
    bad = tmp_path / "w.tar"
    bad.write_bytes(b"junk")
    with pytest.raises(ConfigError, match="not the generator's weight file"):
        load_generator(bad)
    torch.save({"netG_state_dict": {"main.0.weight": torch.zeros(1)}}, bad)
    with pytest.raises(ConfigError, match="do not fit"):
        load_generator(bad)


def test_pretrained_samples():
    try:
        net = load_generator()
    except ConfigError as e:
        pytest.skip(str(e))
    a, b = sample(net, 4, seed=0), sample(net, 4, seed=0)
    np.testing.assert_array_equal(a, b)
    assert a.shape == (4, 64, 64, 3) and 0 <= a.min() and a.max() <= 1
    # faces, not noise: neighbouring pixels agree far more than across the image
    assert np.abs(np.diff(a, axis=1)).mean() < 0.3 * np.abs(a - a.mean((1, 2), keepdims=True)
                                                            ).mean()
    with pytest.raises(ConfigError):
        sample(net, 0)
