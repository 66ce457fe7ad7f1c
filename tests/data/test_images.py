import numpy as np
import pytest

from mi_face.data.color import linear_to_srgb, srgb_to_linear
from mi_face.data.images import read_image, write_exr, write_image, write_png
from mi_face.errors import ImageError


def test_srgb_round_trip():
    x = np.linspace(0, 1, 101)
    assert np.allclose(srgb_to_linear(linear_to_srgb(x)), x, atol=1e-12)
    assert srgb_to_linear(0.5) == pytest.approx(0.21404, abs=1e-5)


def test_exr_round_trip_is_exact(tmp_path):
    img = np.random.default_rng(0).uniform(0, 4, size=(7, 9, 3)).astype(np.float32)
    write_exr(tmp_path / "a.exr", img)
    assert np.array_equal(read_image(tmp_path / "a.exr"), img)


def test_png_round_trip_linearises(tmp_path):
    img = np.random.default_rng(1).uniform(0, 1, size=(6, 5, 3))
    write_png(tmp_path / "a.png", img)
    back = read_image(tmp_path / "a.png")
    assert back.shape == (6, 5, 3)
    assert np.abs(back - img).max() < 0.01  # 8-bit sRGB quantisation


def test_grey_and_rgba_inputs(tmp_path):
    from mi_face.backend import mi

    grey = (np.arange(12, dtype=np.uint8).reshape(3, 4) * 20)
    mi.Bitmap(grey, mi.Bitmap.PixelFormat.Y).write(str(tmp_path / "g.png"))
    g = read_image(tmp_path / "g.png")
    assert g.shape == (3, 4, 3) and np.allclose(g[..., 0], g[..., 2])
    rgba = np.full((2, 2, 4), 200, np.uint8)
    mi.Bitmap(rgba, mi.Bitmap.PixelFormat.RGBA).write(str(tmp_path / "a.png"))
    assert read_image(tmp_path / "a.png").shape == (2, 2, 3)


@pytest.mark.parametrize("name, content, match", [
    ("empty.png", b"", "empty"),
    ("corrupt.png", b"\x89PNG\r\n\x1a\nbroken", "cannot decode"),
    ("notes.txt", b"hello", "unsupported"),
])
def test_bad_images(tmp_path, name, content, match):
    p = tmp_path / name
    p.write_bytes(content)
    with pytest.raises(ImageError, match=match):
        read_image(p)


def test_missing_image(tmp_path):
    with pytest.raises(ImageError, match="no such"):
        read_image(tmp_path / "x.png")


def test_write_checks(tmp_path):
    with pytest.raises(ImageError):
        write_png(tmp_path / "x.png", np.zeros((0, 3, 3)))
    with pytest.raises(ImageError, match="write .exr or .png"):
        write_image(tmp_path / "x.jpg", np.zeros((2, 2, 3)))
