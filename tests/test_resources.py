"""Where mi_face reads its data and keeps its caches."""

from __future__ import annotations

import pytest


def test_a_cache_folder_that_is_a_file_is_one_clear_error(tmp_path, monkeypatch):
    from mi_face.errors import ConfigError
    from mi_face.resources import cache_dir

    f = tmp_path / "cache"
    f.write_text("not a folder")
    monkeypatch.setenv("MI_FACE_CACHE", str(f))
    with pytest.raises(ConfigError, match="is a file; point MI_FACE_CACHE at a folder"):
        cache_dir()
    monkeypatch.setenv("MI_FACE_CACHE", str(tmp_path / "new"))
    assert cache_dir() == tmp_path / "new"
