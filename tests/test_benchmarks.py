"""The scripts in benchmarks/: each parses its options, and a missing input is one line under
the script's name with exit code 2, as in `mi-face` (their measurements are not tests)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

BENCHMARKS = Path(__file__).parents[1] / "benchmarks"


def _run(script: str, *args):
    return subprocess.run([sys.executable, str(BENCHMARKS / script), *map(str, args)],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("script", sorted(p.name for p in BENCHMARKS.glob("*.py")
                                           if not p.name.startswith("_")))  # _x.py: shared
def test_help(script):
    r = _run(script, "--help")
    assert r.returncode == 0, r.stderr
    assert "usage:" in r.stdout


@pytest.mark.parametrize("script, args", [
    ("mofa_identity.py", ["--data", "{missing}"]),
    ("mofa_photometric.py", ["--data", "{missing}"]),
    ("mofa_opt.py", ["--checkpoint", "{missing}"]),
    ("landmark_precision.py", ["--val", "{missing}"]),
    ("fml_identity_signal.py", ["--run", "{missing}"]),
    ("corrective_sampling.py", ["{missing}"]),
    ("stylerig.py", ["--rig", "{missing}"]),
    ("pie.py", ["--rig", "{missing}"]),
])
def test_missing_input_is_one_line(tmp_path, script, args):
    missing = tmp_path / "missing"
    r = _run(script, *[a.format(missing=missing) for a in args], "-o", tmp_path)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"{script}: error: "), r.stderr
    assert str(missing) in lines[0]


def test_mofa_synthetic_runs_the_experiment_end_to_end(tmp_path):
    # The smallest experiment: corpora of 6 + 2 images (a batch of 5 draws each image once),
    # 2 steps, then the results JSON with the settings, the scores before and after and the
    # validation curve.
    import json

    r = _run("mofa_synthetic.py", "--model", "builtin", "--train", 6, "--val", 2, "--steps", 2,
             "--size", 64, "--spp", 4, "--workers", 1, "--width", 8, "--part-lr",
             "translation_z", 1, "-o", tmp_path / "mofa", "--run", "tiny")
    assert r.returncode == 0, r.stderr[-2000:]
    res = json.loads((tmp_path / "mofa_builtin_tiny.json").read_text())
    assert res["part_lr"] == {"translation_z": 1.0} and res["steps"] == 2
    assert res["validation"][-1]["step"] == 2
    for key in ("before", "after", "after_training_images"):
        assert res[key]["images"] == 2 and res[key]["depth_mm"] >= 0
    r = _run("mofa_synthetic.py", "--part-lr", "translation_z", "fast", "-o", tmp_path)
    assert r.returncode == 2 and "MULTIPLIER must be a number" in r.stderr

    # The identity diagnostic on the same run: at scale 1 its identity error is the one
    # `mi-face eval` reports, and with every mode's true coefficient swapped in it is zero.
    r = _run("mofa_identity.py", "--checkpoint", tmp_path / "mofa" / "tiny" / "checkpoint.pt",
             "--data", tmp_path / "mofa" / "val", "--images", 2, "--swap", 1, 100000,
             "-o", tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    ident = json.loads((tmp_path / "mofa_identity_builtin.json").read_text())["runs"]["tiny"]
    assert ident["scaled_identity_mm"]["1.0"] == pytest.approx(res["after"]["identity_mm"])
    assert ident["true_modes_identity_mm"]["100000"] == pytest.approx(0.0, abs=1e-6)
    r = _run("mofa_identity.py", "--swap", 0, "-o", tmp_path)
    assert r.returncode == 2 and "--swap" in r.stderr


def test_fml_pairs_each_held_out_person_with_its_mean_identity_and_one_frame():
    import importlib.util

    spec = importlib.util.spec_from_file_location("fml_bench", BENCHMARKS / "fml.py")
    fml = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fml)
    # 3 people x 2 frames: person 0 better than both, person 1 worse, person 2 equal.
    per_image = {"identity_mm": [1.0, 1.0, 3.0, 3.0, 2.0, 2.0],
                 "identity_baseline_mm": [2.0, 2.0, 2.0, 2.0, 2.0, 2.0],
                 "identity_single_mm": [1.5, 0.5, 2.0, 2.0, 2.0, 2.0]}
    p = fml.paired(per_image, 2)
    assert p["people"] == 3
    assert p["vs_mean_identity"]["better"] == 1
    assert p["vs_mean_identity"]["mean_gain_mm"] == pytest.approx(0.0)
    assert p["vs_one_frame"]["better"] == 0  # person 0's frames average out
    assert 0 < p["vs_mean_identity"]["p_value"] <= 1
