"""Clips in and out: PyAV decoding with frame ranges, image sequences, damaged files."""

import numpy as np
import pytest

pytest.importorskip("av")

from mi_face.data.images import write_png  # noqa: E402
from mi_face.data.video import VideoWriter, is_clip, open_clip, scaled_size  # noqa: E402
from mi_face.errors import ConfigError, ImageError  # noqa: E402


def frame_image(k: int, size=(64, 48)) -> np.ndarray:
    """A frame whose brightness encodes its number k (0..9), so order can be checked."""
    w, h = size
    img = np.full((h, w, 3), 0.05 + 0.08 * k, np.float32)
    img[: h // 2, : w // 2, 0] = 0.9  # a red corner: the orientation
    return img


@pytest.fixture(scope="module")
def clip_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("clip") / "ten.mp4"
    with VideoWriter(path, 10.0, (64, 48)) as v:
        for k in range(10):
            v.write(frame_image(k))
    return path


def test_decoded_frames_keep_order_size_time_and_colour(clip_file):
    clip = open_clip(clip_file)
    assert clip.size == (64, 48) and clip.fps == pytest.approx(10.0) and clip.count == 10
    frames = list(clip.frames())
    assert [f.index for f in frames] == list(range(10))
    assert [f.time for f in frames] == pytest.approx(np.arange(10) / 10.0, abs=1e-6)
    for f in frames:
        assert f.image.shape == (48, 64, 3) and f.image.dtype == np.float32
        # lossy H.264 in 4:2:0: the flat part's level within a few percent
        assert f.image[40:, 40:].mean() == pytest.approx(frame_image(f.index)[40:, 40:].mean(),
                                                         abs=0.02)
        assert f.image[:20, :20, 0].mean() > 0.6  # red corner at the top left
    assert not clip.problems


def test_frame_range_stride_and_scaling(clip_file):
    clip = open_clip(clip_file)
    assert [f.index for f in clip.frames(2, 9, 3)] == [2, 5, 8]
    small = next(iter(clip.frames(max_size=32)))
    assert small.image.shape == (24, 32, 3)
    assert scaled_size((1920, 1080), 512) == (512, 288)
    w, h = scaled_size((101, 51), None)  # even, for 4:2:0 encoders
    assert w % 2 == h % 2 == 0 and abs(w - 101) <= 1 and abs(h - 51) <= 1
    with pytest.raises(ConfigError):
        list(clip.frames(5, 5))
    with pytest.raises(ConfigError):
        list(clip.frames(0, None, 0))


def test_image_sequence_folder(tmp_path):
    for k in range(4):
        write_png(tmp_path / f"f{k:03d}.png", frame_image(k))
    assert is_clip(tmp_path) and not is_clip(tmp_path / "f000.png")
    clip = open_clip(tmp_path)
    assert clip.count == 4 and clip.size == (64, 48)
    frames = list(clip.frames(1))
    assert [f.index for f in frames] == [1, 2, 3]
    assert frames[0].image[40:, 40:].mean() == pytest.approx(
        frame_image(1)[40:, 40:].mean(), abs=0.01)
    # a frame of another size ends the sequence there, recorded
    write_png(tmp_path / "f004.png", frame_image(4, (32, 32)))
    clip = open_clip(tmp_path)
    assert len(list(clip.frames())) == 4 and "32x32" in clip.problems[0]


def test_damaged_and_missing_files_are_one_error(tmp_path, clip_file):
    junk = tmp_path / "junk.mp4"
    junk.write_bytes(np.random.default_rng(0).bytes(5000))
    empty = tmp_path / "empty.mp4"
    empty.write_bytes(b"")
    for path, words in [(junk, "cannot"), (empty, "empty"), (tmp_path / "none.mp4", "no such"),
                        (tmp_path, "no images")]:
        with pytest.raises(ImageError, match=words):
            open_clip(path)
    # truncated: the container's index is lost (an MP4 keeps it at the end), or the frames
    # stop early and say so
    cut = tmp_path / "cut.mp4"
    data = clip_file.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    try:
        clip = open_clip(cut)
    except ImageError as e:
        assert str(cut) in str(e)
    else:
        frames = list(clip.frames())
        assert len(frames) < 10 and clip.problems
