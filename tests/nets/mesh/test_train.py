"""Tiny train / resume / eval / sample / interpolate runs of every mesh-AE model."""

import json

import numpy as np
import pytest
import torch

from mi_face.errors import ConfigError
from mi_face.nets.mesh.train import (
    MeshAEConfig,
    evaluate,
    interpolate_part,
    load_trained,
    sample,
    train,
)

SMALL = {"coma": {"channels": [4, 8], "ratios": [4, 4]},
         "feast": {"channels": [4, 8], "ratios": [2, 4], "feast_m": 4},
         "feast_vae": {"channels": [4, 8], "ratios": [2, 4], "feast_m": 4, "kl_warmup": 3},
         "lwae": {"channels": [4, 8], "ratios": [4, 4]},
         "pca": {}}


def _cfg(path, out, model, **kw):
    base = {"latent": 6, "epochs": 1, "batch_size": 8, "checkpoint_every": 2, **SMALL[model]}
    return MeshAEConfig(data=str(path), out=str(out), model=model, **{**base, **kw})


@pytest.mark.parametrize("model", list(SMALL))
def test_tiny_run_per_model(mesh_data, tmp_path, model):
    ds, path = mesh_data
    res = train(_cfg(path, tmp_path / model, model), progress=lambda m: None)
    assert res["model"] == model and res["n_test"] == 5
    assert np.isfinite(res["mean_mm"]) and res["mean_mm"] > 0
    assert json.loads((tmp_path / model / "metrics.json").read_text())["mean_mm"] == \
        pytest.approx(res["mean_mm"])
    ckpt = tmp_path / model / "checkpoint.pt"
    assert evaluate(ckpt)["mean_mm"] == pytest.approx(res["mean_mm"], rel=1e-5)
    S = sample(ckpt, 2)
    assert S.shape == (2, ds.n_vertices, 3) and np.isfinite(S).all()
    ip = interpolate_part(ckpt, 0, 1, steps=3)
    if model == "lwae":
        assert len(ip["sequences"]) == 4 and len(ip["parts"]) == 4
        assert all(0 <= p["inside_share"] <= 1 for p in ip["parts"])
    else:
        assert ip["parts"] is None
    seq = ip["sequences"][0]
    assert seq.shape == (3, ds.n_vertices, 3)
    # the first frame is the source's reconstruction
    t = load_trained(ckpt)
    net, norm = t.net, t.norm
    _, test = t.split()
    with torch.no_grad():
        rec = norm.inverse(net.decode(net.encode(norm(ds.vertices[test[:1]]))))[0]
    np.testing.assert_allclose(seq[0], rec, atol=1e-3)


def test_losses_fall_and_resume_continues_exactly(mesh_data, tmp_path):
    _, path = mesh_data
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # repeatable reductions for the comparison
    try:
        _resume_check(path, tmp_path)
    finally:
        torch.set_num_threads(threads)


def _resume_check(path, tmp_path):
    whole = train(_cfg(path, tmp_path / "whole", "coma", epochs=3), progress=lambda m: None)
    log = [json.loads(r) for r in (tmp_path / "whole" / "log.jsonl").read_text().splitlines()]
    assert len(log) == whole["steps"]
    assert np.mean([r["loss"] for r in log[-3:]]) < np.mean([r["loss"] for r in log[:3]])
    train(_cfg(path, tmp_path / "part", "coma", epochs=1), progress=lambda m: None)
    msgs = []
    resumed = train(_cfg(path, tmp_path / "part", "coma", epochs=3), resume=True,
                    progress=msgs.append)
    assert any("resumed" in m for m in msgs)
    a = torch.load(tmp_path / "whole" / "checkpoint.pt", weights_only=False)["model"]
    b = torch.load(tmp_path / "part" / "checkpoint.pt", weights_only=False)["model"]
    for k in a:
        torch.testing.assert_close(a[k], b[k], rtol=1e-5, atol=1e-6)
    assert resumed["mean_mm"] == pytest.approx(whole["mean_mm"], rel=1e-4)


def test_extrapolation_split_and_bad_configs(mesh_data, tmp_path):
    _, path = mesh_data
    res = train(_cfg(path, tmp_path / "x", "pca", split="extrapolation:jawOpen"),
                progress=lambda m: None)
    assert res["n_test"] == 3 and res["split"] == "extrapolation:jawOpen"
    with pytest.raises(ConfigError, match="model must be"):
        MeshAEConfig(data=str(path), model="spiral").check()
    with pytest.raises(ConfigError, match="channels for"):
        train(_cfg(path, tmp_path / "y", "coma", channels=[4, 8, 8]), progress=lambda m: None)
    with pytest.raises(ConfigError, match="parts"):
        train(_cfg(path, tmp_path / "z", "lwae", parts=500), progress=lambda m: None)
    with pytest.raises(ConfigError, match="rank"):
        train(_cfg(path, tmp_path / "w", "pca", latent=5000), progress=lambda m: None)
    cfg_file = tmp_path / "c.toml"
    cfg_file.write_text('[mesh_ae]\ndata = "x.npz"\nlearning_rate = 3\n')
    with pytest.raises(ConfigError, match="unknown setting"):
        MeshAEConfig.load(cfg_file)
    with pytest.raises(ConfigError, match="no such mesh-AE checkpoint"):
        evaluate(tmp_path / "none.pt")
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(ConfigError, match="not a readable mesh-AE checkpoint"):
        evaluate(tmp_path / "junk.pt")


def test_a_run_is_not_replaced_without_resume_or_overwrite(mesh_data, tmp_path):
    _, path = mesh_data
    train(_cfg(path, tmp_path / "r", "pca"), progress=lambda m: None)
    with pytest.raises(ConfigError, match="holds a mesh-AE run.*--resume.*--overwrite"):
        train(_cfg(path, tmp_path / "r", "pca"), progress=lambda m: None)
    assert train(_cfg(path, tmp_path / "r", "pca"), overwrite=True,
                 progress=lambda m: None)["model"] == "pca"
