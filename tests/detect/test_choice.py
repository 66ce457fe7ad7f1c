"""Which detector a fit uses (`fitting.inputs.fit_detector`), whatever is installed here."""

from __future__ import annotations

import dataclasses

import pytest

from mi_face.errors import ConfigError


@pytest.fixture
def installed(monkeypatch):
    """Pretend exactly the given backends are installed; `detector(name)` returns its name."""
    import mi_face.detect as detect

    def pretend(*names):
        monkeypatch.setattr(detect, "available", lambda: list(names))
        monkeypatch.setattr(detect, "detector", lambda name: name)

    return pretend


def test_auto_prefers_dense_points_where_the_model_has_their_correspondence(installed,
                                                                            builtin):
    from mi_face.fitting.inputs import fit_detector

    installed("dlib", "dlib-hog", "mediapipe")
    assert fit_detector("auto", builtin) == "mediapipe"
    # a mesh of another topology has no correspondence: dlib's 68 points
    other = dataclasses.replace(builtin, triangles=builtin.triangles[::-1].copy())
    assert fit_detector("auto", other) == "dlib"
    installed("mediapipe")  # its points then ask for the correspondence (its own error)
    assert fit_detector("auto", other) == "mediapipe"
    installed("dlib", "dlib-hog")
    assert fit_detector("auto", builtin) == "dlib"
    assert fit_detector("mediapipe", builtin) == "mediapipe"  # a name is taken as given


def test_no_detector_and_unknown_names(installed, builtin):
    from mi_face.detect import DetectorMissing
    from mi_face.fitting.inputs import fit_detector

    installed()
    with pytest.raises(DetectorMissing, match=r"mi_face\[dense\].*mi_face\[detect\]"):
        fit_detector("auto", builtin)
    with pytest.raises(ConfigError, match="choose from auto, dlib"):
        fit_detector("opencv", builtin)
