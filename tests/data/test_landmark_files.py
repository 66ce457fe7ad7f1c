"""iBUG .pts files with and without their header read alike."""

import numpy as np
import pytest

from mi_face.data.landmarks2d import read_landmarks, write_pts
from mi_face.errors import LandmarkError


def test_pts_with_and_without_header(tmp_path):
    pts = np.random.default_rng(0).uniform(10, 200, (68, 2))
    write_pts(tmp_path / "a.pts", pts)
    bare = tmp_path / "b.pts"  # 300-W's markup as some copies ship it: 68 `x y` lines
    bare.write_text("".join(f"{x + 0.5:.6f} {y + 0.5:.6f}\n" for x, y in pts))
    a, b = read_landmarks(tmp_path / "a.pts")[0], read_landmarks(bare)[0]
    np.testing.assert_allclose(a, pts, atol=1e-3)  # written to 3 decimals
    np.testing.assert_allclose(b, pts, atol=1e-5)
    for text in ("version: 1\n1 2\n", "1 2 3\n4 5 6\n", "{\n1 2\n", "hello world\n"):
        (tmp_path / "c.pts").write_text(text)
        with pytest.raises(LandmarkError):
            read_landmarks(tmp_path / "c.pts")
