"""The photo texture: UV rasterization and what the camera saw, in the model's UV layout."""

import numpy as np
import pytest

from mi_face.camera import Camera
from mi_face.integrators.texture import photo_texture, uv_texels


def test_uv_texels_cover_the_layout_with_exact_barycentrics():
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    tris = np.array([[0, 1, 2], [0, 2, 3]])
    rows, cols, tri, bary = uv_texels(uv, tris, 8)
    assert len(rows) == 64 and len(np.unique(rows * 8 + cols)) == 64  # each texel once
    assert np.allclose(bary.sum(1), 1) and (bary >= -1e-6).all()
    # the texel centre is the barycentric mix of its triangle's UV corners (v up)
    centre = np.einsum("mk,mkd->md", bary, uv[tris[tri]]) * 8
    assert np.allclose(centre[:, 0], cols + 0.5) and np.allclose(8 - centre[:, 1], rows + 0.5)


def test_photo_texture_takes_the_image_where_the_face_is_seen(ict_face):
    from mi_face.integrators.render import render_image

    model = ict_face
    cam = Camera.from_fov(160, 160, 25)
    lay = model.layout()
    code = lay.default()
    image = render_image(model, code, cam, "raster")
    V = model.shape(code.alpha, code.delta)
    tex = photo_texture(model, lay.join(code), V, cam, image, size=128)
    assert 0.2 < tex.seen.mean() < tex.covered.mean() <= 1.0
    assert np.all(tex.photo[~tex.seen] == 0) and np.isfinite(tex.photo).all()
    seen = tex.photo[tex.seen]
    assert seen.mean() > 0.05  # lit skin, not background
    # a frontal face: the texels the camera saw are mostly the front of the face
    assert tex.albedo[tex.covered].min() >= 0


def test_the_texel_layout_is_cached_on_disk_for_the_next_process(ict_face, tmp_path,
                                                                  monkeypatch):
    from mi_face.integrators import texture

    monkeypatch.setenv("MI_FACE_CACHE", str(tmp_path))
    texture._model_texels.cache_clear()  # as a fresh process finds it
    built = texture._model_texels(ict_face, 64)
    assert len(list(tmp_path.glob("uv_texels_*.npz"))) == 1
    texture._model_texels.cache_clear()
    monkeypatch.setattr(texture, "uv_texels", lambda *a: pytest.fail("recomputed"))
    loaded = texture._model_texels(ict_face, 64)
    for a, b in zip(built, loaded, strict=True):
        assert np.array_equal(a, b)
    rows, cols, tri, bary = uv_texels(ict_face.uv, ict_face.uv_triangles, 64)
    assert np.array_equal(loaded[0], rows) and np.array_equal(loaded[2], tri)
    assert np.array_equal(loaded[4], ict_face.triangles[tri])
    assert np.allclose(loaded[3], bary, atol=1e-7)
    texture._model_texels.cache_clear()


def test_models_without_uv_are_refused(small):
    from mi_face.errors import ConfigError

    lay = small.layout()
    with pytest.raises(ConfigError, match="no texture coordinates"):
        photo_texture(small, lay.join(lay.default()), small.mean_shape, Camera.from_fov(32),
                      np.zeros((32, 32, 3), np.float32))
