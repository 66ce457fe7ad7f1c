import json

import numpy as np
import pytest

from mi_face.code import Code, CodeLayout
from mi_face.errors import CodeError


def test_mofa_layout_has_257_values():
    layout = CodeLayout(80, 64, 80)
    assert layout.size == 257
    s = layout.slices()
    assert s["alpha"] == slice(0, 80) and s["gamma"] == slice(230, 257)


def test_split_join_round_trip_single_and_batch():
    layout = CodeLayout(5, 4, 3)
    x = np.random.default_rng(0).normal(size=layout.size)
    c = layout.split(x)
    assert c.gamma.shape == (3, 9) and c.rotation.shape == (3,)
    assert np.array_equal(layout.join(c), x)
    X = np.random.default_rng(1).normal(size=(7, layout.size))
    cb = layout.split(X)
    assert cb.alpha.shape == (7, 5) and cb.gamma.shape == (7, 3, 9)
    assert np.array_equal(layout.join(cb), X)
    # gamma is channel-major: value c*9 + b is channel c, basis b.
    assert cb.gamma[2, 1, 4] == X[2, layout.slices()["gamma"]][1 * 9 + 4]


def test_default_code_is_frontal_and_unit_lit():
    c = CodeLayout(2, 2, 2).default(distance_mm=500)
    assert np.allclose(c.rotation, 0) and np.allclose(c.translation, [0, 0, 500])
    assert np.allclose(c.gamma[:, 0] * 0.282095, 1.0, atol=1e-6)


def test_wrong_sizes_and_nan_are_rejected():
    layout = CodeLayout(3, 2, 1)
    with pytest.raises(CodeError, match="needs"):
        layout.split(np.zeros(10))
    c = layout.default()
    c.alpha = np.zeros(4)
    with pytest.raises(CodeError, match="alpha"):
        layout.join(c)
    c = layout.default()
    c.delta = np.array([0.0, np.nan])
    with pytest.raises(CodeError, match="NaN"):
        layout.validate(c)


def test_json_round_trip(tmp_path):
    layout = CodeLayout(3, 2, 1)
    c = layout.split(np.arange(layout.size, dtype=float))
    p = tmp_path / "c.json"
    layout.save(c, p)
    d = json.loads(p.read_text())
    assert d["format"] == "mi_face.code" and len(d["alpha"]) == 3
    assert np.array_equal(layout.join(layout.load(p)), layout.join(c))
    assert isinstance(layout.load(p), Code)


@pytest.mark.parametrize("text, match", [
    ("{not json", "JSON"),
    ('{"alpha": []}', "not an mi_face code"),
    ('{"format": "mi_face.code", "alpha": [0]}', "lacks"),
])
def test_bad_code_files(tmp_path, text, match):
    p = tmp_path / "bad.json"
    p.write_text(text)
    with pytest.raises(CodeError, match=match):
        CodeLayout(1, 1, 1).load(p)


def test_missing_code_file(tmp_path):
    with pytest.raises(CodeError, match="no such"):
        CodeLayout(1, 1, 1).load(tmp_path / "nope.json")
