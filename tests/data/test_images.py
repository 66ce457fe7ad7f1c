import numpy as np
import pytest

from mi_face.data.color import linear_to_srgb, srgb_to_linear
from mi_face.data.images import read_image, write_exr, write_image, write_png
from mi_face.errors import ImageError


def test_the_encoding_tables_give_the_formula():
    """linear_to_srgb8 (a table with exact encoding in the bins a code boundary cuts) equals
    rounding the formula everywhere, the boundaries included; encoded_to_linear equals
    srgb_to_linear of every 8- and 16-bit code."""
    from mi_face.data.color import encoded_to_linear, linear_to_srgb8

    def rounded(c):
        return np.round(np.clip(linear_to_srgb(c), 0.0, 1.0) * 255.0).astype(np.uint8)

    boundaries = srgb_to_linear((np.arange(255) + 0.5) / 255.0)
    near = np.concatenate([np.nextafter(boundaries, k) for k in (-1.0, 1.0)] + [boundaries])
    rng = np.random.default_rng(0)
    for c in (np.linspace(-0.1, 1.1, 2_000_001), rng.random(10 ** 6) ** 4, near,
              near.astype(np.float32), rng.random((64, 64, 3)).astype(np.float32)):
        assert np.array_equal(linear_to_srgb8(c), rounded(c))
    assert linear_to_srgb8(np.array([np.nan, -np.inf, np.inf])).tolist() == [0, 0, 255]
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        codes = np.arange(top + 1).astype(dtype)
        got = encoded_to_linear(codes)
        assert got.dtype == np.float32
        assert np.allclose(got, srgb_to_linear(codes / top), rtol=1e-6, atol=1e-9)
    with pytest.raises(TypeError, match="uint8 or uint16"):
        encoded_to_linear(np.zeros(3, np.float32))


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


def _photo(tmp_path, name, h=600, w=900, **save):
    from PIL import Image

    rng = np.random.default_rng(5)
    a = (rng.uniform(0, 255, (h // 30, w // 30, 3))).astype(np.uint8)
    im = Image.fromarray(a).resize((w, h), Image.Resampling.NEAREST)
    im.save(tmp_path / name, **save)
    return np.asarray(im)


def test_photo_formats_read_as_rgb(tmp_path):
    from PIL import Image

    a = _photo(tmp_path, "p.png", 60, 90)
    Image.fromarray(a).convert("CMYK").save(tmp_path / "cmyk.jpg")
    Image.fromarray(a).convert("P").save(tmp_path / "palette.png")
    Image.fromarray(a[..., 0].astype(np.uint16) * 257).save(tmp_path / "grey16.png")
    for name in ("cmyk.jpg", "palette.png", "grey16.png"):
        img = read_image(tmp_path / name)
        assert img.shape == (60, 90, 3) and np.isfinite(img).all() and img.max() > 0.1, name
    g = read_image(tmp_path / "grey16.png")
    assert np.allclose(g[..., 0], srgb_to_linear(a[..., 0] / 255.0), atol=1e-4)


def test_exif_orientation_is_applied(tmp_path):
    from PIL import Image

    a = _photo(tmp_path, "p.png", 60, 90)
    im = Image.fromarray(a)
    exif = im.getexif()
    exif[0x0112] = 6  # "rotate 90 CW to display"
    im.save(tmp_path / "r.jpg", exif=exif, quality=95)
    assert read_image(tmp_path / "r.jpg").shape == (90, 60, 3)


def test_truncated_jpeg_is_an_error(tmp_path):
    _photo(tmp_path, "p.jpg", quality=95)
    data = (tmp_path / "p.jpg").read_bytes()
    (tmp_path / "cut.jpg").write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageError, match="truncated"):
        read_image(tmp_path / "cut.jpg")


@pytest.mark.parametrize("name", ["big.jpg", "big.png"])
def test_large_photos_are_read_reduced_by_area(tmp_path, name):
    from mi_face.data.images import read_image_bounded

    _photo(tmp_path, name, 1500, 3000, **({"quality": 98} if name.endswith("jpg") else {}))
    full = read_image(tmp_path / name)
    small, scale = read_image_bounded(tmp_path / name, 500)
    assert small.shape == (250, 500, 3) and scale == pytest.approx(500 / 3000)
    # the area average of the full image, in linear RGB (the JPEG was decoded reduced)
    ref = full.reshape(250, 6, 500, 6, 3).mean((1, 3))
    assert np.abs(small - ref).mean() < 0.01
    same, one = read_image_bounded(tmp_path / name, 4000)
    assert one == 1.0 and same.shape == full.shape


def test_observations_of_a_large_photo_scale_their_landmarks(tmp_path):
    from mi_face.data.landmarks2d import write_pts
    from mi_face.fitting import read_observations

    _photo(tmp_path, "big.png", 2000, 2000)
    pts = np.random.default_rng(0).uniform(400, 1600, (68, 2))
    write_pts(tmp_path / "big.pts", pts)
    (obs,), camera, (scale,) = read_observations([tmp_path / "big.png"],
                                                 [tmp_path / "big.pts"], 25.0, 500)
    assert (camera.width, camera.height) == (500, 500) and scale == 0.25
    assert np.allclose(obs.landmarks, pts * 0.25, atol=1e-3)


def test_the_camera_comes_from_the_exif_focal_length(tmp_path):
    from PIL import Image

    from mi_face.data.images import exif_focal_px
    from mi_face.fitting import read_observations

    im = Image.fromarray(np.zeros((600, 900, 3), np.uint8))
    exif = im.getexif()
    exif.get_ifd(0x8769)[0xA405] = 50  # FocalLengthIn35mmFilm
    im.save(tmp_path / "f.jpg", exif=exif)
    im.save(tmp_path / "plain.jpg")
    f = 50 * np.hypot(900, 600) / np.hypot(36, 24)  # scaled to the full-frame diagonal
    assert exif_focal_px(tmp_path / "f.jpg") == pytest.approx(f)
    assert exif_focal_px(tmp_path / "plain.jpg") is None
    _, cam, (scale,) = read_observations([tmp_path / "f.jpg"], max_size=450)
    assert scale == 0.5 and cam.fx == pytest.approx(0.5 * f) and cam.width == 450
    _, cam, _ = read_observations([tmp_path / "f.jpg"], fov_y_deg=25.0)
    _, plain, _ = read_observations([tmp_path / "plain.jpg"])
    assert cam == plain  # --fov, or no EXIF: the 25 degree default
