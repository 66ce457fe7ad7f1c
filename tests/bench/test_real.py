"""The real-face benchmark: its measures on known answers, its readers on the shared data, and
`mi-face bench real --quick` end to end."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mi_face.bench.real import (
    INNER,
    _consistency,
    aflw_points,
    aligned_nme,
    box_nme,
    eye_nme,
    read_300w_points,
)


def _face(rng):
    pts = rng.uniform(50, 150, (68, 2))
    pts[36], pts[45] = (60, 100), (140, 100)  # outer eye corners 80 px apart
    return pts


def test_nme_divides_by_the_eye_corners_and_the_box():
    truth = _face(np.random.default_rng(0))
    moved = truth + [3.0, 4.0]  # 5 px off every point
    assert eye_nme(moved, truth) == pytest.approx(5 / 80)
    w, h = truth.max(0) - truth.min(0)
    assert box_nme(moved, truth) == pytest.approx(5 / np.sqrt(w * h))
    assert eye_nme(truth, truth) == 0


def test_aligned_nme_ignores_a_similarity_but_not_a_mirror():
    rng = np.random.default_rng(1)
    P = rng.normal(0, 30, (51, 3))
    c, s = np.cos(0.4), np.sin(0.4)
    R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    box = P[:, :2]
    assert aligned_nme(2.5 * P @ R.T + [10, -4, 7], P, box) < 1e-9
    mirrored = P * [1, 1, -1]  # depth flipped: no rotation undoes it
    assert aligned_nme(mirrored, P, box) > 0.05


def test_consistency_of_identities_that_tell_people_apart():
    """Two people with two frames each, frames of one person 0.1 mm apart and the people 2 mm:
    ratio ~0.05, rank-1 100 %, and a frame made far off shows in both."""
    from mi_face.model.builtin import builtin_model

    model = builtin_model().truncated(4, 2, 2)
    a = model.shape(np.array([1.0, 0, 0, 0]), np.zeros(2))
    b = model.shape(np.array([-1.0, 0.5, 0, 0]), np.zeros(2))
    nudge = np.zeros_like(a)
    nudge[:, 2] = 0.1
    items = [("p", a), ("p", a + nudge), ("q", b), ("q", b + nudge)]
    r = _consistency(model, items, population_mm=4.0)
    assert r["within_mm"] < 0.15 < r["between_mm"]
    assert r["ratio"] < 0.2 and r["rank1"] == 1.0
    assert r["between_to_population"] == pytest.approx(r["between_mm"] / 4.0)
    bad = _consistency(model, [("p", a), ("p", b), ("q", b), ("q", a)], population_mm=4.0)
    assert bad["ratio"] > 0.9 and bad["rank1"] == 0.0


def test_readers_of_the_shared_real_data(shared_data):
    real = shared_data / "real"
    if not real.is_dir():
        pytest.skip(f"{real} not present")
    pts = read_300w_points(sorted((real / "faces300w").glob("*.pts"))[0])
    assert pts.shape == (68, 2) and np.isfinite(pts).all()
    p = aflw_points(sorted((real / "aflw2000").glob("*.mat"))[0])
    assert p.shape == (68, 3)
    # y up, z toward the camera: the nose tip above the chin and in front of the eyes
    assert p[30, 1] > p[8, 1] and p[30, 2] > p[[36, 45], 2].mean()
    assert len(INNER) == 51


@pytest.mark.slow
def test_bench_real_quick_end_to_end(tmp_path, shared_data):
    if not (shared_data / "real").is_dir():
        pytest.skip("no real data in the shared folder")
    from mi_face.detect import available

    if "mediapipe" not in available():
        pytest.skip("the dense detector is not installed")
    r = subprocess.run([sys.executable, "-m", "mi_face.cli", "bench", "real", "--quick",
                        "--model", "builtin", "--iterations", "1", "-o", str(tmp_path),
                        "--json"], capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert (tmp_path / "real_builtin_quick_iterations-1.json").is_file()
    assert set(res["aflw2000"]["summary"]) == {"mean face", "landmarks", "opt"}
    assert 0 < res["aflw2000"]["summary"]["landmarks"]["nme_3d"] < 0.2
    ident = res["identity"]["summary"]["opt"]
    assert ident["within_mm"] > 0 and ident["between_mm"] > 0 and 0 <= ident["rank1"] <= 1
    assert "worse_than_before" in ident
    for d in res["detectors"].values():
        assert 0 <= d["found"] <= 1 and d["photos"] == 8
