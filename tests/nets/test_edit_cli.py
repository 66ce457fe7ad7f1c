"""`mi-face edit` and `mi-face rig train|eval` end to end on small inputs, and their refusals."""

import json

import numpy as np
import pytest

from mi_face.cli import main
from mi_face.nets.stylerig import RigConfig, train_rignet
from tests.nets.rig_fixtures import ENCODER, reader_or_skip, tiny_corpus


@pytest.fixture(scope="module")
def rig_file(tmp_path_factory):
    reader = reader_or_skip()
    d = tmp_path_factory.mktemp("rig")
    tiny_corpus(reader, 4).save(d / "corpus.npz")
    train_rignet(RigConfig(out=str(d / "run"), encoder=str(ENCODER), corpus=str(d /
                                                                             "corpus.npz"),
                           steps=1, batch_size=1, samples=200), progress=lambda m: None)
    return d / "run" / "checkpoint.pt"


def test_edit_samples(rig_file, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["edit", "--sample", "2", "--yaw", "-20", "20", "--expression", "jawOpen=0.6",
                 "--light", "60,10", "--mix", "pose", "--rig", str(rig_file), "-o", str(out),
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert [e["edit"] for e in report[0]["edits"]] == [
        "pose_yaw-20", "pose_yaw+20", "expression_jawOpen+0.6", "light_az+60_el+10"]
    assert report[0]["edits"][0]["target_pitch_yaw_deg"][1] == pytest.approx(-20)
    for name in ("contact_sheet.png", "mixing.png", "edits.json", "face00.png",
                 "face01_pose_yaw+20.png", "face01_pose_yaw+20_reconstruction.png"):
        assert (out / name).is_file(), name
    from mi_face.data.images import read_image

    sheet = read_image(out / "contact_sheet.png")
    assert sheet.shape == (4 * 256, 5 * 256, 3)  # 2 faces x (face, reconstruction) rows
    assert read_image(out / "mixing.png").shape == (512, 512, 3)
    # the output is not replaced without being asked
    assert main(["edit", "--sample", "1", "--yaw", "10", "--rig", str(rig_file),
                 "-o", str(out)]) != 0


@pytest.mark.slow
def test_edit_a_portrait(rig_file, tmp_path, shared_data):
    photo = shared_data / "photos" / "einstein.jpg"
    out = tmp_path / "portrait"
    assert main(["edit", str(photo), "--yaw", "15", "--pie-steps", "2", "1",
                 "--rig", str(rig_file), "-o", str(out)]) == 0
    for name in ("einstein.png", "einstein_photo.png", "einstein_pose_yaw+15.png",
                 "embedding.pt", "contact_sheet.png"):
        assert (out / name).is_file(), name


@pytest.mark.parametrize("args, message", [
    (["--sample", "2"], "no edit asked for"),
    (["--sample", "2", "--expression", "notAShape=1"], "unknown expression"),
    (["--sample", "2", "--expression", "jawOpen"], "NAME=WEIGHT"),
    (["--sample", "2", "--light", "north"], "AZIMUTH,ELEVATION"),
    (["--sample", "2", "--light", "0,120"], "elevation"),
    (["--sample", "0", "--yaw", "1"], "between 1 and 64"),
    (["img.png", "--sample", "2", "--yaw", "1"], "not both"),
    (["img.png", "--mix", "pose"], "needs --sample"),
    (["--sample", "1", "--yaw", "1", "--pie-steps", "1", "1"], "needs an IMAGE"),
])
def test_edit_refusals(rig_file, tmp_path, capsys, args, message):
    assert main(["edit", *args, "--rig", str(rig_file), "-o", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


def test_edit_without_a_rig(tmp_path, capsys):
    assert main(["edit", "--sample", "1", "--yaw", "5", "--rig", str(tmp_path / "none.pt"),
                 "-o", str(tmp_path / "o")]) != 0
    assert "no such RigNet checkpoint" in capsys.readouterr().err


@pytest.mark.slow
def test_rig_train_and_eval(tmp_path, capsys):
    reader_or_skip()
    run = tmp_path / "run"
    assert main(["rig", "train", "--encoder", str(ENCODER), "--steps", "1", "--corpus-size",
                 "3", "--batch-size", "1", "-o", str(run)]) == 0
    assert (run / "checkpoint.pt").is_file() and (run / "corpus.npz").is_file()
    assert main(["rig", "train", "--encoder", str(ENCODER), "--steps", "1", "-o",
                 str(run)]) != 0  # a fresh run over a finished one
    assert "--resume" in capsys.readouterr().err
    assert main(["rig", "eval", str(run / "checkpoint.pt"), "--latents", "3"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["pose"]) == {"pitch", "yaw"} and np.isfinite(report["identity_spread_mm"])

