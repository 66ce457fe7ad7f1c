"""Training augmentations: the image and its landmarks move together; draws repeat per step."""

import numpy as np

from mi_face.nets.augment import augment


def batch(B=4, H=24, W=32, seed=0):
    rng = np.random.default_rng(seed)
    lm = rng.uniform(4, 20, (B, 68, 2)).astype(np.float32)
    images = rng.uniform(0, 1, (B, H, W, 3)).astype(np.float32)
    for i in range(B):  # a marker pixel under landmark 0
        images[i, int(lm[i, 0, 1]), int(lm[i, 0, 0])] = 5.0
    return {"images": images, "landmarks": lm, "confidence": np.ones((B, 68), np.float32)}


def marker(image):
    (y, x), = np.argwhere(image[..., 0] == 5.0)
    return x, y


def test_shift_moves_the_image_and_its_landmarks_together():
    b = batch()
    before = {k: v.copy() for k, v in b.items()}
    augment(b, seed=0, step=3, width=32, shift=4)
    moved = b["landmarks"] - before["landmarks"]
    assert np.allclose(moved, np.round(moved), atol=1e-4)  # whole pixels
    moved = np.round(moved)
    assert np.abs(moved).max() <= 4 and np.abs(moved).max() > 0
    for i in range(4):
        assert np.array_equal(moved[i], np.broadcast_to(moved[i, 0], (68, 2)))  # one per image
        assert marker(b["images"][i]) == tuple(int(v) for v in b["landmarks"][i, 0])
        dx, dy = (int(v) for v in moved[i, 0])
        # The content moved; the vacated border repeats the edge pixels.
        src = before["images"][i]
        H, W = src.shape[:2]
        assert np.array_equal(b["images"][i][max(dy, 0):H + min(dy, 0), max(dx, 0):W + min(dx, 0)],
                              src[max(-dy, 0):H - max(dy, 0), max(-dx, 0):W - max(dx, 0)])


def test_landmarks_shifted_out_of_the_frame_lose_their_confidence():
    b = batch(B=1)
    b["landmarks"][0, :3] = [[0.5, 10], [31.5, 10], [10, 23.5]]  # at the borders
    dropped = 0
    for step in range(20):
        c = {k: v.copy() for k, v in b.items()}
        augment(c, seed=1, step=step, width=32, shift=2)
        u, v = c["landmarks"][0, :, 0], c["landmarks"][0, :, 1]
        outside = (u < 0) | (u > 32) | (v < 0) | (v > 24)
        assert np.array_equal(c["confidence"][0] == 0, outside)
        dropped += outside.sum()
    assert dropped > 0


def test_gains_scale_each_channel_within_the_range_and_repeat_per_step():
    b, c = batch(), batch()
    augment(b, seed=0, step=7, width=32, gain=0.2)
    augment(c, seed=0, step=7, width=32, gain=0.2)
    assert np.array_equal(b["images"], c["images"])
    ratio = b["images"] / batch()["images"]
    g = ratio[:, :1, :1, :]
    assert np.allclose(ratio, g, rtol=1e-5)  # one gain per image and channel
    assert (g >= 0.8).all() and (g <= 1.2).all() and g.std() > 0
    assert np.array_equal(b["landmarks"], batch()["landmarks"])


def test_no_augmentation_leaves_the_batch_alone():
    b = batch()
    augment(b, seed=0, step=0, width=32)
    assert all(np.array_equal(v, batch()[k]) for k, v in b.items())


def test_mirroring_says_which_images_it_mirrored():
    b = batch(B=16)
    augment(b, seed=0, step=5, width=32, mirror=True)
    flip = b["mirrored"]
    assert flip.dtype == bool and 0 < flip.sum() < 16
    original = batch(B=16)["images"]
    assert np.array_equal(b["images"][flip], original[flip][:, :, ::-1])
    assert np.array_equal(b["images"][~flip], original[~flip])
