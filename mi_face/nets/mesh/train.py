"""Training, evaluation, sampling and part interpolation of the mesh autoencoders.

`mi-face mesh-ae train --config FILE.toml [--resume]` trains one model (coma, feast,
feast_vae, lwae, pca) on one split of a `data.MeshDataset`. The loop is deterministic given
the seed: epoch e visits the training meshes in the permutation drawn from (seed, e), so a run
resumed from its checkpoint (written atomically every `checkpoint_every` steps and at the end)
continues with exactly the batches it would have seen. `log.jsonl` has one line per step;
`metrics.json` the test errors at the end (per-vertex Euclidean distance in mm after undoing
the normalisation, mean and std as in 001 Tables 1-3).
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ...errors import ConfigError
from ...fileio import atomic_path, atomic_write_text
from ..checkpoints import load_checkpoint, run_folder
from ..config import load_config
from .data import MeshDataset
from .local_weights import local_weights
from .models import GraphAE, LocallyWeightedAE, PCAModel, n_parameters
from .sampling import mesh_hierarchy

KINDS = ("coma", "feast", "feast_vae", "lwae", "pca")
# 001 Fig. 1 (six poolings 2-2-2-4-4-4) as published. CoMA / LWAE (000 Tables 1-2: four x4
# poolings of 53k vertices to 208) scaled to the ~2k-vertex meshes of `data.generate`: three
# x4 poolings end at ~35 vertices, the size of CoMA's own coarsest mesh (20 of 5023).
DEFAULT_CHANNELS = {"coma": (16, 16, 32), "lwae": (16, 16, 32),
                    "feast": (16, 32, 64, 96, 128, 256), "feast_vae": (16, 32, 64, 96, 128, 256)}
DEFAULT_RATIOS = {"coma": (4, 4, 4), "lwae": (4, 4, 4),
                  "feast": (2, 2, 2, 4, 4, 4), "feast_vae": (2, 2, 2, 4, 4, 4)}


@dataclass
class MeshAEConfig:
    data: str = ""                  # a MeshDataset .npz (mi-face mesh-ae data)
    out: str = "mesh_ae_out"
    model: str = "coma"             # one of KINDS
    split: str = "interpolation"    # or "extrapolation:<expression>"
    latent: int = 64
    channels: list = field(default_factory=list)   # default per model (DEFAULT_CHANNELS)
    ratios: list = field(default_factory=list)     # down-sampling ratios (DEFAULT_RATIOS)
    cheb_k: int = 6
    feast_m: int = 16
    parts: int = 4                  # LWAE: K local weights and projections
    variant: str = "full"           # LWAE: full, no_weights, no_projection
    cycle_weight: float = 1.0       # LWAE: 0 removes the cycle-consistency loss
    nmf_sparsity: float = 1e-3
    kl_weight: float = 1e-3         # VAE: final KL weight (001 eq. 3)
    kl_warmup: int = 1000           # VAE: steps over which the KL weight grows to kl_weight
    epochs: int = 20
    batch_size: int = 16
    lr: float = 1e-3
    lr_decay: float = 0.99          # per epoch
    checkpoint_every: int = 200
    seed: int = 0

    @classmethod
    def load(cls, path) -> MeshAEConfig:
        return load_config(cls, path, "mesh_ae")

    def check(self) -> None:
        if not self.data:
            raise ConfigError("config: `data` (a mesh dataset .npz) is required")
        if self.model not in KINDS:
            raise ConfigError(f"config: model must be one of {', '.join(KINDS)}")
        if min(self.latent, self.epochs, self.batch_size, self.checkpoint_every) < 1:
            raise ConfigError("config: latent, epochs, batch_size, checkpoint_every must be >= 1")
        if self.variant not in LocallyWeightedAE.VARIANTS:
            raise ConfigError(f"config: variant must be one of "
                              f"{', '.join(LocallyWeightedAE.VARIANTS)}")
        if not (np.isfinite(self.lr) and self.lr > 0):
            raise ConfigError(f"config: lr must be a finite number > 0, not {self.lr}")

    def resolved_channels(self):
        return tuple(self.channels) if self.channels else DEFAULT_CHANNELS.get(self.model, ())

    def resolved_ratios(self):
        return tuple(self.ratios) if self.ratios else DEFAULT_RATIOS.get(self.model, ())


@dataclass(frozen=True)
class Normalizer:
    """x_n = (x - mean) / scale, with the training meshes' per-vertex mean and one scale."""

    mean: np.ndarray
    scale: float

    @classmethod
    def fit(cls, X: np.ndarray) -> Normalizer:
        mean = X.mean(0)
        return cls(mean.astype(np.float32), float(np.std(X - mean)) or 1.0)

    def __call__(self, X) -> torch.Tensor:
        return torch.from_numpy(((np.asarray(X) - self.mean) / self.scale).astype(np.float32))

    def inverse(self, x: torch.Tensor) -> np.ndarray:
        return x.detach().numpy().astype(np.float64) * self.scale + self.mean


def build_model(cfg: MeshAEConfig, ds: MeshDataset, train_idx: np.ndarray, norm: Normalizer):
    """The network for `cfg` on the dataset's topology (hierarchy cached per topology)."""
    try:
        return _build(cfg, ds, train_idx, norm)
    except ValueError as e:   # sizes that do not fit the mesh, too many parts, ...
        raise ConfigError(f"config: {e}") from None


def _build(cfg: MeshAEConfig, ds: MeshDataset, train_idx: np.ndarray, norm: Normalizer):
    torch.manual_seed(cfg.seed)
    if cfg.model == "pca":
        return PCAModel(ds.n_vertices, cfg.latent).fit(norm(ds.vertices[train_idx]).numpy())
    channels, ratios = cfg.resolved_channels(), cfg.resolved_ratios()
    if len(channels) != len(ratios):
        raise ValueError(f"{len(channels)} channels for {len(ratios)} ratios")
    h = mesh_hierarchy(norm.mean, ds.triangles, ratios)
    if cfg.model == "lwae":
        level = len(ratios)
        coarse = ds.vertices[train_idx][:, h.vertex_ids(level)]
        W = local_weights(h.positions(level), coarse, cfg.parts, cfg.nmf_sparsity,
                          seed=cfg.seed)
        return LocallyWeightedAE(h, W, cfg.latent, channels, cfg.cheb_k, cfg.variant,
                                 cfg.cycle_weight, cfg.seed)
    return GraphAE(h, "cheb" if cfg.model == "coma" else "feast", channels, cfg.latent,
                   cfg.cheb_k, cfg.feast_m, variational=cfg.model == "feast_vae",
                   kl_weight=cfg.kl_weight, kl_warmup=cfg.kl_warmup)


def _batches(cfg: MeshAEConfig, n: int, epoch: int) -> list[np.ndarray]:
    order = np.random.default_rng([cfg.seed, epoch]).permutation(n)
    return [order[i:i + cfg.batch_size] for i in range(0, n, cfg.batch_size)
            if len(order[i:i + cfg.batch_size]) >= min(2, n)]


def _save(path: Path, net, optimizer, step: int, cfg: MeshAEConfig, norm: Normalizer) -> None:
    state = {"model": net.state_dict(), "optimizer": optimizer.state_dict() if optimizer
             else None, "step": step, "config": dataclasses.asdict(cfg),
             "norm_mean": torch.from_numpy(norm.mean), "norm_scale": norm.scale,
             "torch_rng": torch.get_rng_state()}
    if isinstance(net, LocallyWeightedAE):
        state["lwae_gen"] = net.gen.get_state()
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


@dataclass(frozen=True)
class Trained:
    """A loaded checkpoint: the network (eval mode), its config, normaliser and dataset."""

    net: torch.nn.Module
    cfg: MeshAEConfig
    norm: Normalizer
    ds: MeshDataset

    def split(self, spec: str | None = None):
        return self.ds.split(spec or self.cfg.split, self.cfg.seed)


def load_trained(path) -> Trained:
    p = Path(path)
    state = load_checkpoint(p, "mesh-AE checkpoint")
    try:
        cfg = MeshAEConfig(**state["config"])
        norm = Normalizer(state["norm_mean"].numpy(), float(state["norm_scale"]))
    except (KeyError, TypeError, AttributeError) as e:
        raise ConfigError(f"{p}: not a mesh-AE checkpoint (no valid {e})") from None
    ds = MeshDataset.load(cfg.data)
    train_idx, _ = ds.split(cfg.split, cfg.seed)
    net = build_model(cfg, ds, train_idx, norm)
    net.load_state_dict(state["model"])
    return Trained(net.eval(), cfg, norm, ds)


def _trained(model) -> Trained:
    """A checkpoint path or an already loaded `Trained` (read a checkpoint once, use it often)."""
    return model if isinstance(model, Trained) else load_trained(model)


def train(cfg: MeshAEConfig, resume: bool = False, progress=print,
          overwrite: bool = False) -> dict:
    """Train (or with `resume` continue) the mesh-AE run of `cfg` in `cfg.out`; a folder that
    holds a run is refused unless `resume` or `overwrite`, and locked while it is written."""
    with run_folder(cfg.out, resume, overwrite, "mesh-AE run"):
        return _train(cfg, resume, progress)


def _train(cfg: MeshAEConfig, resume: bool, progress) -> dict:
    from ..threads import configure

    configure()
    ds = MeshDataset.load(cfg.data)
    train_idx, test_idx = ds.split(cfg.split, cfg.seed)
    if len(train_idx) < 2 or len(test_idx) < 1:
        raise ConfigError(f"split {cfg.split!r} leaves {len(train_idx)} training and "
                          f"{len(test_idx)} test meshes")
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.pt"
    norm = Normalizer.fit(ds.vertices[train_idx].astype(np.float64))
    net = build_model(cfg, ds, train_idx, norm)
    atomic_write_text(out / "config.json", json.dumps(dataclasses.asdict(cfg), indent=1))
    t_start = time.perf_counter()
    if cfg.model == "pca":
        _save(ckpt, net, None, 0, cfg, norm)
        return _finish(out, Trained(net.eval(), cfg, norm, ds), 0,
                       time.perf_counter() - t_start, progress)
    optimizer = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    start = 0
    log = out / "log.jsonl"
    if resume and ckpt.is_file():
        state = load_checkpoint(ckpt, "mesh-AE checkpoint")
        net.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        if "lwae_gen" in state:
            net.gen.set_state(state["lwae_gen"])
        start = state["step"]
        progress(f"resumed from {ckpt} at step {start}")
    elif log.exists():
        log.unlink()
    X = ds.vertices[train_idx]
    per_epoch = len(_batches(cfg, len(train_idx), 0))
    total = cfg.epochs * per_epoch
    progress(f"{cfg.model}: {n_parameters(net)} parameters, {len(train_idx)} training meshes, "
             f"{per_epoch} steps per epoch, {total} steps")
    net.train()
    step = start
    for epoch in range(start // per_epoch, cfg.epochs):
        for group in optimizer.param_groups:
            group["lr"] = cfg.lr * cfg.lr_decay ** epoch
        for i, b in enumerate(_batches(cfg, len(train_idx), epoch)):
            if epoch * per_epoch + i < step:
                continue
            t0 = time.perf_counter()
            loss, parts = net.loss(norm(X[b]), step)
            if not torch.isfinite(loss):
                raise ConfigError(f"step {step}: the loss is not finite; lower the learning "
                                  "rate")
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            step += 1
            with open(log, "a") as f:
                f.write(json.dumps({"step": step, "epoch": epoch, "loss": loss.item(), **parts,
                                    "seconds": time.perf_counter() - t0}) + "\n")
            if step % cfg.checkpoint_every == 0 or step == total:
                _save(ckpt, net, optimizer, step, cfg, norm)
            if step % max(1, total // 20) == 0 or step == total:
                progress(f"  step {step}/{total} (epoch {epoch + 1}): loss {loss.item():.4f}")
    _save(ckpt, net, optimizer, step, cfg, norm)
    return _finish(out, Trained(net.eval(), cfg, norm, ds), step,
                   time.perf_counter() - t_start, progress)


def _finish(out: Path, trained: Trained, steps: int, seconds: float, progress) -> dict:
    metrics = evaluate(trained)
    metrics.update({"steps": steps, "train_seconds": seconds})
    atomic_write_text(out / "metrics.json", json.dumps(metrics, indent=1))
    progress(f"  test: {metrics['mean_mm']:.3f} +- {metrics['std_mm']:.3f} mm per vertex "
             f"({metrics['n_test']} meshes)")
    return metrics


@torch.no_grad()
def reconstruct(net, norm: Normalizer, V: np.ndarray, batch: int = 64) -> np.ndarray:
    """(S, N, 3) mm through encode -> decode."""
    out = [norm.inverse(net.decode(net.encode(norm(V[i:i + batch]))))
           for i in range(0, len(V), batch)]
    return np.concatenate(out)


def evaluate(model, split: str | None = None) -> dict:
    """Per-vertex Euclidean error (mm) on the test meshes of the checkpoint's split (or
    `split`): mean, std and median over all test vertices, the time per mesh, and the
    do-nothing baseline (the training mean mesh) on the same meshes. `model`: a checkpoint
    path or a `Trained`."""
    t = _trained(model)
    net, cfg, norm, ds = t.net, t.cfg, t.norm, t.ds
    _, test = t.split(split)
    t0 = time.perf_counter()
    err = np.linalg.norm(reconstruct(net, norm, ds.vertices[test]) - ds.vertices[test], axis=-1)
    ms = (time.perf_counter() - t0) * 1e3 / len(test)
    res = {"model": cfg.model, "variant": cfg.variant if cfg.model == "lwae" else None,
           "split": split or cfg.split, "latent": _latent_size(net), "n_test": int(len(test)),
           "mean_mm": float(err.mean()), "std_mm": float(err.std()),
           "median_mm": float(np.median(err)), "ms_per_mesh": ms,
           "parameters": n_parameters(net),
           "baseline_mean_mm": float(np.linalg.norm(ds.vertices[test] - norm.mean,
                                                    axis=-1).mean())}
    return res


def _latent_size(net) -> int:
    """The bottleneck: Z, except for the LWAE without projections, whose K part codes come
    straight from the encoder features (K x Z values)."""
    if isinstance(net, LocallyWeightedAE) and net.variant == "no_projection":
        return net.latent * net.parts
    return net.latent


@torch.no_grad()
def latent_gaussian(t: Trained):
    """(mu, L): the latent prior, N(0, I) for the VAE; for the others (which have no prior
    of their own) the mean and Cholesky factor of the training meshes' codes."""
    net, norm = t.net, t.norm
    if t.cfg.model == "feast_vae":
        return torch.zeros(net.latent), torch.eye(net.latent)
    train_idx, _ = t.split()
    Z = torch.cat([net.encode(norm(t.ds.vertices[train_idx[i:i + 64]]))
                   for i in range(0, len(train_idx), 64)]).double()
    C = torch.cov(Z.T) + 1e-6 * torch.eye(Z.shape[1], dtype=Z.dtype)
    return Z.mean(0).float(), torch.linalg.cholesky(C).float()


@torch.no_grad()
def sample(model, n: int, seed: int = 0) -> np.ndarray:
    """(n, N, 3) mm decoded from the latent prior (`latent_gaussian`)."""
    t = _trained(model)
    mu, L = latent_gaussian(t)
    g = torch.Generator().manual_seed(seed)
    return t.norm.inverse(t.net.decode(mu + torch.randn(n, len(mu), generator=g) @ L.T))


@torch.no_grad()
def interpolate_part(model, source: int, target: int, steps: int = 9,
                     part: int | None = None) -> dict:
    """Move one part code (LWAE) or the whole code from test mesh `source` to `target`.

    Returns the decoded sequences (one per part, (steps, N, 3) mm) and, for the LWAE, the
    locality of each part's change: the share of the displacement energy sum |x_1 - x_0|^2 that
    falls on the vertices the part's weight map dominates (000 Fig. 18, measured), next to the
    share of vertices there (what an unlocalised change would give).
    """
    t = _trained(model)
    net, norm, ds = t.net, t.norm, t.ds
    _, test = t.split()
    if not (0 <= source < len(test) and 0 <= target < len(test)):
        raise ConfigError(f"source and target must be test-mesh numbers below {len(test)}")
    X = norm(ds.vertices[test[[source, target]]])
    alphas = torch.linspace(0, 1, steps)
    if not isinstance(net, LocallyWeightedAE):
        z = net.encode(X)
        seq = norm.inverse(net.decode(z[0] + alphas[:, None] * (z[1] - z[0])))
        return {"alphas": alphas.tolist(), "sequences": [seq], "parts": None}
    if part is not None and not 0 <= part < net.parts:
        raise ConfigError(f"--part must be a part number below {net.parts}, got {part}")
    p = net.encode_parts(X)
    regions = part_regions_full(net)
    parts = range(net.parts) if part is None else [part]
    seqs, report = [], []
    for k in parts:
        codes = p[0].repeat(steps, 1, 1)
        codes[:, k] = p[0, k] + alphas[:, None] * (p[1, k] - p[0, k])
        seq = norm.inverse(net.decode_parts(codes))
        seqs.append(seq)
        energy = ((seq[-1] - seq[0]) ** 2).sum(-1)
        inside = regions == k
        report.append({"part": k, "inside_share": float(energy[inside].sum() /
                                                        max(energy.sum(), 1e-30)),
                       "area_share": float(inside.mean()),
                       "max_displacement_mm": float(np.sqrt(energy.max()))})
    return {"alphas": alphas.tolist(), "sequences": seqs, "parts": report,
            "region": regions}


def part_regions_full(net: LocallyWeightedAE) -> np.ndarray:
    """The dominant part of every full-resolution vertex: the coarse weight maps carried up
    through the up-sampling matrices (the variant without weights uses the learned map of the
    full model's NMF, so that ablations are scored on the same regions)."""
    h = net.hierarchy
    W = net.W_nmf.numpy()
    return h.to_full(W, len(h.levels) - 1).argmax(1)
