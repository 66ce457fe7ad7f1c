"""Self-supervised MoFA training: encoder -> code -> Dr.Jit decoder -> MoFA loss (ch. 4.5-4.7),
the multi-level model's (`network = "multilevel"`, ch. 5.5, `nets.multilevel`) and face model
learning from multi-frame data (`network = "fml"`, ch. 6, `nets.fml`).

`mi-face train --config FILE.toml [--resume]`. The loop is deterministic given the seed: the
batch and the vertex samples of step t are drawn from generators seeded with (seed, t), so a
run resumed from a checkpoint sees exactly the batches it would have seen (the parameters then
agree with an uninterrupted run up to the rounding of parallel float reductions).
Checkpoints (encoder, optimizer, step, config) are written atomically every
`checkpoint_every` steps and at the end; `log.jsonl` has one line per step, `val.jsonl` one
per validation; `curves.png` plots both. `init = CHECKPOINT` fine-tunes another run's encoder
(its weights; the optimizer and the schedule start afresh).

The multi-level model trains in the two phases of ch. 5.5.3: the base level alone for
`pretrain_steps`, then both levels with the correctives' priors, whose rates are
`corrective_lr` times `lr`; the thesis' fine-tuning weights are a `weight_schedule` that
starts at `pretrain_steps` (docs/model_learning.md). `identity_modes` keeps a model's first identity
modes only: the deficient base of the experiment, whose codes then differ from the corpus'.

FML trains on a multi-frame corpus (`mi-face corpus --frames M`): a batch is `batch_size`
people with all their frames, and a distributed run shares the people out.

Distributed data-parallel: run under `torchrun --nproc_per_node N -m mi_face.cli train ...`;
each process takes its share of every batch, gradients are averaged over gloo, rank 0 writes.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ..errors import ConfigError
from ..fileio import atomic_path, atomic_write_text
from ..losses import LossWeights
from .augment import augment
from .checkpoints import load_checkpoint, run_folder
from .config import load_config
from .encoders import PART_LR


@dataclass
class TrainConfig:
    data: str | list = ""  # corpus folder (mi-face corpus), or a list of them read as one
    # with a list of data: each batch item drawn from corpus k with probability
    # data_weights[k] / sum (a real-photo corpus mixed with a rendered one); empty: every
    # image of all of them alike
    data_weights: list = field(default_factory=list)
    val_data: str = ""  # optional held-out corpus
    out: str = "train_out"
    model: str = ""  # default: the corpus' model
    identity_modes: int = 0  # keep the model's first K identity modes (0: all of them)
    network: str = "mofa"  # "multilevel": + learned correctives (ch. 5); "fml": ch. 6
    geometry_correctives: int = 64  # C of F_g (thesis: 500)
    reflectance_correctives: int = 64  # C of F_r (thesis: 500)
    corrective_weights: dict = field(default_factory=dict)  # losses.CorrectiveWeights fields
    # Rate multipliers of the corrective groups over `lr` (thesis ch. 5.5.3: 5 and 10)
    corrective_lr: dict = field(default_factory=dict)
    pretrain_steps: int = 0  # multilevel: steps of the base level alone before the correctives
    graph_nodes: int = 521  # fml: nodes of the deformation graph (thesis)
    identity_dims: int = 64  # fml: g, the learned identity's size (thesis: 500)
    appearance_dims: int = 64  # fml: the learned appearance's size
    fml_weights: dict = field(default_factory=dict)  # fml: losses.FMLWeights fields
    fml_lr: dict = field(default_factory=dict)  # fml: rate multipliers, fml.FML_LR's keys
    identity_features: str = "branch"  # fml: what the identity heads read (fml.IDENTITY_FEATURES)
    encoder: str = "resnet18"  # or "alexnet"
    width: int = 32  # backbone width (64 is ResNet-18 / AlexNet size)
    grid: int = 4  # the last feature map is pooled to grid x grid cells (1: global average)
    input_size: int = 120  # larger images are shrunk to this for the encoder (0: never)
    batch_size: int = 5  # thesis
    steps: int = 200
    optimizer: str = "adam"  # or "adadelta" (thesis)
    lr: float = 1e-4  # adadelta: 0.1 (thesis)
    lr_schedule: str = "constant"  # or "cosine" (to zero at `steps`)
    # Learning-rate multipliers of head parts over encoders.PART_LR, e.g. {translation_z = 1}
    part_lr: dict = field(default_factory=dict)
    mirror: bool = False  # mirror a random half of each batch (images and landmarks)
    shift: int = 0  # shift each image (and its landmarks) by up to this many pixels
    gain: float = 0.0  # scale each image's channels by gains in [1 - gain, 1 + gain]
    samples: int = 2000  # vertices per image and step; 0: all
    landmarks: bool = False  # the surrogate landmark loss (eq. 4.9)
    # Lanes the camera cannot see (hidden by the face) leave the photometric term: a ray cast
    # per image and step (nets.decoder.CameraVisibility); the thesis culls back faces only.
    visibility: bool = False
    # Each lane's photometric residual weighed by its view cosine (losses.foreshortening):
    # grazing lanes cover few pixels and straddle the outline; the thesis weighs all equally.
    foreshortening: bool = False
    weights: dict = field(default_factory=dict)  # LossWeights fields (thesis defaults)
    # A staged loss: weight -> [[step, value], ...], the weight is `value` from `step` on
    # (before the first step, `weights` holds), e.g. {"photo": [[8000, 0.15]]}.
    weight_schedule: dict = field(default_factory=dict)
    # Not MoFA: a supervised term on the corpus' true identity coefficients (the supervision
    # of Richardson et al. 2016 on synthetic faces), a reference for what the encoder can learn.
    supervised_identity: float = 0.0
    checkpoint_every: int = 50
    validate_every: int = 50
    val_images: int = 16
    seed: int = 0
    init: str = ""  # a checkpoint whose encoder weights start the run (fine-tuning)

    @classmethod
    def load(cls, path) -> TrainConfig:
        return load_config(cls, path, "train")

    def check(self) -> None:
        if not self.data:
            raise ConfigError("config: `data` (a corpus folder) is required")
        if self.data_weights:
            n = 1 if isinstance(self.data, str) else len(self.data)
            w = np.asarray(self.data_weights, dtype=float)
            if len(w) != n or not np.all(np.isfinite(w)) or (w < 0).any() or w.sum() <= 0:
                raise ConfigError(f"config: data_weights needs one weight >= 0 per corpus of "
                                  f"data ({n}), not all zero")
            if self.network == "fml":
                raise ConfigError("config: data_weights is for the mofa and multilevel "
                                  "networks (FML's batches are people)")
        if self.network not in NETWORKS:
            raise ConfigError(f"config: network must be {' or '.join(NETWORKS)}, not "
                              f"{self.network!r}")
        if self.identity_modes < 0 or self.pretrain_steps < 0 or \
                self.geometry_correctives < 1 or self.reflectance_correctives < 1:
            raise ConfigError("config: identity_modes and pretrain_steps must be >= 0, the "
                              "corrective sizes >= 1")
        if self.network == "fml" and self.supervised_identity:
            raise ConfigError("config: supervised_identity is for the mofa and multilevel "
                              "networks (FML learns its identity model)")
        if self.identity_modes and self.supervised_identity:
            raise ConfigError("config: supervised_identity needs the corpus' identity modes; "
                              "it cannot be used with identity_modes")
        from ..losses import CorrectiveWeights, FMLWeights
        from .fml import FML_LR, IDENTITY_FEATURES
        from .multilevel import CORRECTIVE_LR

        if self.network == "fml":
            if self.encoder != "resnet18" or self.mirror:
                raise ConfigError("config: fml needs encoder = resnet18 and no mirroring (a "
                                  "mirrored frame shows another identity than its person's)")
            if self.weights or self.weight_schedule:
                raise ConfigError("config: fml's loss weights are fml_weights (weights and "
                                  "weight_schedule are MoFA's)")
            if self.graph_nodes < 4 or self.identity_dims < 1 or self.appearance_dims < 1:
                raise ConfigError("config: graph_nodes must be >= 4, identity_dims and "
                                  "appearance_dims >= 1")
            if self.identity_features not in IDENTITY_FEATURES:
                raise ConfigError(f"config: identity_features must be "
                                  f"{' or '.join(IDENTITY_FEATURES)}, not "
                                  f"{self.identity_features!r}")
        for name, allowed in (("corrective_weights", CorrectiveWeights.__dataclass_fields__),
                              ("corrective_lr", CORRECTIVE_LR),
                              ("fml_weights", FMLWeights.__dataclass_fields__),
                              ("fml_lr", FML_LR)):
            bad = set(getattr(self, name)) - set(allowed)
            if bad:
                raise ConfigError(f"config: unknown {name} key(s) {', '.join(sorted(bad))}; "
                                  f"they are {', '.join(allowed)}")
            if not all(_is_weight(v) for v in getattr(self, name).values()):
                raise ConfigError(f"config: {name} values must be finite numbers >= 0")
        if self.optimizer not in ("adam", "adadelta"):
            raise ConfigError(f"config: optimizer must be adam or adadelta, not {self.optimizer}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise ConfigError(f"config: lr_schedule must be constant or cosine, not "
                              f"{self.lr_schedule}")
        if self.batch_size < 1 or self.steps < 1 or self.checkpoint_every < 1 or \
                self.validate_every < 1 or self.width < 1:
            raise ConfigError("config: batch_size, steps, checkpoint_every, validate_every and "
                              "width must be >= 1")
        if self.network != "fml" and self.batch_size < 2:
            raise ConfigError("config: batch_size must be >= 2 (the encoder's batch "
                              "normalisation needs two images a step)")
        if not 1 <= self.grid <= MAX_GRID:
            raise ConfigError(f"config: grid must be 1..{MAX_GRID} (cells of the last feature "
                              f"map), not {self.grid}")
        if not (np.isfinite(self.lr) and self.lr >= 0):  # 0: a run that only evaluates
            raise ConfigError(f"config: lr must be a finite number >= 0, not {self.lr}")
        if self.seed < 0 or self.samples < 0 or self.val_images < 0:
            raise ConfigError("config: seed, samples and val_images must be >= 0")
        if not _is_weight(self.supervised_identity):
            raise ConfigError("config: supervised_identity must be a finite weight >= 0")
        if self.shift < 0 or not 0 <= self.gain < 1:
            raise ConfigError("config: shift must be >= 0 and gain in [0, 1)")
        if self.input_size < 0 or 0 < self.input_size < 32:
            raise ConfigError("config: input_size must be 0 (the corpus size) or >= 32")
        bad = set(self.part_lr) - set(PART_LR)
        if bad:
            raise ConfigError(f"config: unknown part(s) in part_lr: {', '.join(sorted(bad))}; "
                              f"the parts are {', '.join(PART_LR)}")
        if not all(_is_weight(v) for v in self.part_lr.values()):
            raise ConfigError("config: part_lr multipliers must be finite numbers >= 0")
        names = {f.name for f in dataclasses.fields(LossWeights)}
        bad = (set(self.weights) | set(self.weight_schedule)) - names
        if bad:
            raise ConfigError(f"config: unknown loss weight(s) {', '.join(sorted(bad))}")
        for name, stages in self.weight_schedule.items():
            if not _is_schedule(stages):
                raise ConfigError(f"config: weight_schedule.{name} must be [[step, value], ...] "
                                  "with steps >= 0 in increasing order and finite values")


NETWORKS = ("mofa", "multilevel", "fml")
# The encoder's last feature map (120 px input, stride 32) has 4x4 cells; pooling it to more
# cells only repeats them, and at 1000 the first head layer alone needed 51 GB.
MAX_GRID = 16


def _is_weight(v) -> bool:
    """A finite number >= 0 (not a bool, which Python counts as an int)."""
    return isinstance(v, (int, float)) and not isinstance(v, bool) and bool(np.isfinite(v)) \
        and v >= 0


def _is_schedule(stages) -> bool:
    """[[step, value], ...] with integer steps >= 0 in increasing order and finite values."""
    try:
        pairs = [(s, float(v)) for s, v in stages]
    except (TypeError, ValueError):
        return False
    steps = [s for s, _ in pairs]
    return (bool(pairs) and all(type(s) is int and s >= 0 for s in steps)
            and steps == sorted(set(steps)) and all(np.isfinite(v) for _, v in pairs))


def loss_weights(cfg: TrainConfig, step: int) -> LossWeights:
    """The loss weights of a step: `weights` over the thesis defaults, then the stages of
    `weight_schedule` reached by `step`; no landmark term without `landmarks`."""
    w = dataclasses.replace(LossWeights(), **cfg.weights)
    for name, stages in cfg.weight_schedule.items():
        for at, value in stages:
            if step >= at:
                w = dataclasses.replace(w, **{name: float(value)})
    return w if cfg.landmarks else dataclasses.replace(w, land=0.0)


def supervised_identity_loss(codes: torch.Tensor, b: dict, alpha: slice) -> torch.Tensor:
    """Per-image mean squared error of the predicted identity against the batch's true one, in
    prior units, averaged over the batch; mirrored images count 0 (a mirrored face has another
    identity than its code's)."""
    truth = torch.from_numpy(b["codes"][:, alpha]).to(codes.dtype)
    keep = torch.from_numpy(~b.get("mirrored", np.zeros(len(codes), bool))).to(codes.dtype)
    return (((codes[:, alpha] - truth) ** 2).mean(1) * keep).mean()


def _dist():
    """(rank, world) under torchrun, else (0, 1)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("gloo")
    return (torch.distributed.get_rank(), world) if world > 1 else (0, 1)


def build(cfg: TrainConfig):
    """(corpus, model, camera, encoder, decoder) of a training run; for the multi-level
    network and FML the "encoder" is the whole network (`MultiLevelNet`: encoder, heads and
    corrective bases; `FMLNet`: towers, identity branch and the learned face model) and the
    decoder theirs."""
    from ..data.corpus import Corpora

    corpus = Corpora([cfg.data] if isinstance(cfg.data, str) else cfg.data)
    model, camera, encoder = _networks(cfg, corpus.manifest)
    if corpus.get([0])["codes"].shape[1] != corpus_model(cfg, corpus.manifest).layout().size:
        raise ConfigError(f"the corpus was made for another model ({corpus.manifest['model']})")
    frames = corpus.manifest.get("frames", 1) if cfg.network == "fml" else 1
    if cfg.batch_size > len(corpus) // frames and not cfg.data_weights:
        what = "people" if frames > 1 else "images"
        raise ConfigError(f"config: batch_size = {cfg.batch_size}, but the corpus has "
                          f"{len(corpus) // frames} {what}; a batch draws each once")
    if cfg.supervised_identity and any(p.manifest.get("renderer") == "photos"
                                       for p in corpus.parts):
        raise ConfigError("config: supervised_identity needs true codes, which a corpus of "
                          "real photos (mi-face corpus --photos) does not have")
    return corpus, model, camera, encoder, make_decoder(cfg, model, camera)


def make_decoder(cfg: TrainConfig, model, camera):
    """The decoder + loss of the run's network at step 0's weights."""
    if cfg.network == "fml":
        from ..losses import FMLWeights
        from .fml import FMLDecoder, deformation_graph

        return FMLDecoder(model, deformation_graph(model, cfg.graph_nodes), camera,
                          FMLWeights(**cfg.fml_weights), cfg.samples or None, seed=cfg.seed,
                          visibility=cfg.visibility, foreshortening=cfg.foreshortening)
    if cfg.network == "multilevel":
        from ..losses import CorrectiveWeights
        from .multilevel import MultiLevelDecoder

        return MultiLevelDecoder(model, camera, loss_weights(cfg, 0),
                                 CorrectiveWeights(**cfg.corrective_weights),
                                 cfg.samples or None, seed=cfg.seed,
                                 visibility=cfg.visibility, foreshortening=cfg.foreshortening)
    from .decoder import MoFADecoder

    return MoFADecoder(model, camera, loss_weights(cfg, 0), cfg.samples or None, seed=cfg.seed,
                       visibility=cfg.visibility, foreshortening=cfg.foreshortening)


def corpus_model(cfg: TrainConfig, manifest: dict):
    """The model the corpus' true codes belong to (all its modes)."""
    from ..model.importers import load_model

    return load_model(cfg.model or manifest["model"])


def _networks(cfg: TrainConfig, manifest: dict):
    """The model (with `identity_modes` of them), camera and a freshly initialised network
    for a corpus' manifest (the checkpoint keeps the manifest, so a trained network loads
    without its corpus)."""
    from ..camera import Camera
    from .encoders import Encoder

    model = corpus_model(cfg, manifest)
    if cfg.identity_modes:
        if cfg.identity_modes > model.n_id:
            raise ConfigError(f"config: identity_modes = {cfg.identity_modes}, but the model "
                              f"has {model.n_id}")
        model = model.truncated(n_id=cfg.identity_modes)
    camera = Camera.from_fov(manifest["size"], manifest["size"], manifest["fov_y_deg"])
    torch.manual_seed(cfg.seed)
    if cfg.network == "fml":
        from .fml import FMLNet, deformation_graph, frame_model

        layout = frame_model(model).layout()
    else:
        layout = model.layout()
    encoder = Encoder(layout, layout.join(layout.default()), cfg.encoder, cfg.width,
                      blendshapes=model.expression_kind == "blendshape", grid=cfg.grid,
                      input_size=cfg.input_size)
    if cfg.network == "fml":
        encoder = FMLNet(model, deformation_graph(model, cfg.graph_nodes), encoder,
                         cfg.identity_dims, cfg.appearance_dims, cfg.identity_features)
    elif cfg.network == "multilevel":
        from .multilevel import MultiLevelNet

        encoder = MultiLevelNet(model, encoder, cfg.geometry_correctives,
                                cfg.reflectance_correctives)
    return model, camera, encoder


def make_optimizer(cfg: TrainConfig, encoder) -> torch.optim.Optimizer:
    """Adam or AdaDelta over the encoder's per-part groups, as training builds it."""
    extra = {"multilevel": cfg.corrective_lr, "fml": cfg.fml_lr}
    groups = encoder.param_groups(cfg.lr, cfg.part_lr, extra[cfg.network]) \
        if cfg.network in extra else encoder.param_groups(cfg.lr, cfg.part_lr)
    for g in groups:
        g["initial_lr"] = g["lr"]
    if cfg.optimizer == "adam":
        return torch.optim.Adam(groups, lr=cfg.lr)
    return torch.optim.Adadelta(groups, lr=cfg.lr)


def _set_learning_rate(cfg: TrainConfig, optimizer, step: int) -> None:
    """The rate of `step` from the schedule: a function of the step alone, so a resumed run
    continues the schedule exactly."""
    f = 1.0 if cfg.lr_schedule == "constant" else \
        0.5 * (1 + float(np.cos(np.pi * step / cfg.steps)))  # plain float: checkpoints
    for g in optimizer.param_groups:
        g["lr"] = g["initial_lr"] * f


def batch_indices(cfg: TrainConfig, step: int, n: int) -> np.ndarray:
    return np.random.default_rng([cfg.seed, step]).choice(n, cfg.batch_size, replace=False) \
        if cfg.batch_size <= n else np.random.default_rng([cfg.seed, step]).integers(
            0, n, cfg.batch_size)


def weighted_indices(cfg: TrainConfig, step: int, corpus) -> np.ndarray:
    """Step `step`'s batch with `data_weights`: per item a corpus drawn by its weight, then
    an image of it drawn uniformly (a function of the step alone, as `batch_indices`)."""
    rng = np.random.default_rng([cfg.seed, step, 1])
    w = np.asarray(cfg.data_weights, dtype=float)
    parts = rng.choice(len(w), cfg.batch_size, p=w / w.sum())
    sizes = np.diff(corpus.offsets)
    return corpus.offsets[parts] + (rng.random(cfg.batch_size) * sizes[parts]).astype(int)


def training_batch(cfg: TrainConfig, corpus, step: int, width: int, rank: int = 0,
                   world: int = 1) -> dict:
    """Process `rank`'s share of step `step`'s augmented batch. The augmentation is drawn for
    the whole batch before it is shared out, so the processes of a distributed run see the
    batch one process would (each its own images with their own shifts and gains), not
    copies of one share's draws. For FML the batch is `batch_size` people with all their
    frames (consecutive rows), shared out by person."""
    frames = corpus.manifest.get("frames", 1) if cfg.network == "fml" else 1
    people = weighted_indices(cfg, step, corpus) if cfg.data_weights else \
        batch_indices(cfg, step, len(corpus) // frames)
    rows = (people[:, None] * frames + np.arange(frames)).ravel()
    b = augment(corpus.get(rows), cfg.seed, step, width, cfg.mirror, cfg.shift, cfg.gain)
    mine = (np.arange(len(rows)) // frames) % world == rank
    return {k: v[mine] for k, v in b.items()}


def _save(path: Path, encoder, optimizer, step: int, cfg: TrainConfig,
          manifest: dict) -> None:
    state = {"encoder": encoder.state_dict(), "optimizer": optimizer.state_dict(),
             "step": step, "config": dataclasses.asdict(cfg), "manifest": manifest,
             "torch_rng": torch.get_rng_state()}
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def load_encoder_state(encoder, state: dict, path) -> None:
    try:
        encoder.load_state_dict(state["encoder"])
    except RuntimeError:
        raise ConfigError(f"{path}: its encoder does not match the config (another model, "
                          "network, encoder, width, grid, corrective sizes or an older "
                          "mi_face)") from None


def init_from(net, state: dict, path) -> None:
    """Start `net` from another run's weights (`init`): a run of the same network loads as
    a whole; a MoFA encoder starts a multi-level network's base encoder (its pre-training,
    ch. 5.5.3) or an FML network's per-frame towers (without its identity and albedo heads,
    which FML replaces). An encoder of more identity modes than `net`'s model gives its first
    ones (a model truncated by `identity_modes` keeps the leading modes)."""
    from .fml import FMLNet
    from .multilevel import MultiLevelNet

    weights = dict(state["encoder"])
    target = net
    mofa = not any(k.startswith(("correctives.", "identity_basis")) for k in weights)
    if isinstance(net, (MultiLevelNet, FMLNet)) and mofa:
        target = net.encoder
    own = target.state_dict()
    if isinstance(net, FMLNet) and mofa:
        weights = {k: v for k, v in weights.items()
                   if not k.startswith(("head.parts.alpha.", "head.parts.beta."))}
    for key in ("head.parts.alpha.weight", "head.parts.alpha.bias",
                "encoder.head.parts.alpha.weight", "encoder.head.parts.alpha.bias"):
        if key in weights and key in own and weights[key].shape[0] > own[key].shape[0]:
            weights[key] = weights[key][: own[key].shape[0]]
    for key in ("head.mean", "encoder.head.mean"):  # the mean code of the model's own layout
        if key in own:
            weights[key] = own[key]
    load_encoder_state(target, {"encoder": weights}, path)


def _trained_state(path) -> dict:
    """A checkpoint or exported encoder that names its corpus (the model and camera)."""
    state = load_checkpoint(path)
    if "manifest" not in state:
        raise ConfigError(f"{path}: a checkpoint of an older mi_face (no corpus manifest); "
                          "retrain it")
    return state


def load_encoder(path):
    """(encoder in eval mode, model, camera, config) of a `mi-face train` checkpoint or an
    exported encoder."""
    state = _trained_state(path)
    cfg = TrainConfig(**state["config"])
    model, camera, encoder = _networks(cfg, state["manifest"])
    load_encoder_state(encoder, state, path)
    encoder.eval()
    return encoder, model, camera, cfg


def export_encoder(checkpoint, out) -> Path:
    """Write a checkpoint's encoder alone: its weights, step, config and corpus manifest,
    without the optimizer state and RNG that resuming needs (a third of the size). `mi-face
    eval`, `fit --init` and a config's `init` read it as they read the checkpoint."""
    state = _trained_state(checkpoint)
    out = Path(out)
    with atomic_path(out) as tmp:
        torch.save({k: state[k] for k in ("encoder", "step", "config", "manifest")}, tmp)
    return out


def _keep_records_up_to(path: Path, step: int) -> None:
    """Drop the log records after `step` (a killed run logs steps its checkpoint lacks; the
    resumed run repeats them); a fresh run (step 0) starts an empty log."""
    if not path.is_file():
        return
    keep = []
    for line in path.read_text().splitlines() if step else []:
        try:
            if json.loads(line)["step"] <= step:
                keep.append(line)
        except (ValueError, KeyError, TypeError):  # a line cut short by the kill
            pass
    atomic_write_text(path, "".join(line + "\n" for line in keep))


def train(cfg: TrainConfig, resume: bool = False, progress=print,
          overwrite: bool = False) -> dict:
    """Train (or with `resume` continue) the run of `cfg` in `cfg.out`; a folder that holds a
    run is refused unless `resume` or `overwrite`, and locked while this process writes it."""
    cfg.check()
    with run_folder(cfg.out, resume, overwrite, "training run", writer=_dist()[0] == 0):
        return _train(cfg, resume, progress)


def _train(cfg: TrainConfig, resume: bool, progress) -> dict:
    from .threads import configure

    configure()
    rank, world = _dist()
    corpus, model, camera, encoder, decoder = build(cfg)
    out = Path(cfg.out)
    ckpt = out / "checkpoint.pt"
    optimizer = make_optimizer(cfg, encoder)
    start = 0
    if resume and ckpt.is_file():
        state = load_checkpoint(ckpt)
        if "optimizer" not in state:
            raise ConfigError(f"{ckpt}: an exported encoder, which cannot resume a run; start "
                              "a run from it with init instead")
        load_encoder_state(encoder, state, ckpt)
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        start = state["step"]
        progress(f"resumed from {ckpt} at step {start}")
    elif resume:
        progress(f"no checkpoint in {out}; starting from step 0")
    if cfg.init and start == 0:
        # Fine-tuning: the weights come from the other run, the optimizer and the schedule
        # start afresh (a resumed fine-tune continues from its own checkpoint instead).
        init_from(encoder, load_checkpoint(cfg.init), cfg.init)
        progress(f"encoder initialised from {cfg.init}")
    net = encoder
    multilevel = cfg.network == "multilevel"
    frames = corpus.manifest.get("frames", 1)
    items = len(corpus) // (frames if cfg.network == "fml" else 1)
    if cfg.batch_size > items:
        progress(f"warning: batch_size {cfg.batch_size} is more than the corpus' {items} "
                 f"{'people' if cfg.network == 'fml' else 'images'}: every batch repeats "
                 "them (drawn with replacement)")
    if world > 1:
        # The multi-level heads have no gradient while the base pre-trains.
        net = torch.nn.parallel.DistributedDataParallel(encoder,
                                                        find_unused_parameters=multilevel)
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "config.json", json.dumps(dataclasses.asdict(cfg), indent=1))
    log = out / "log.jsonl"
    if rank == 0:
        for name in ("log.jsonl", "val.jsonl"):
            _keep_records_up_to(out / name, start)
    val = None
    if cfg.val_data and rank == 0:
        from ..data.corpus import Corpus

        val = Corpus(cfg.val_data)
    alpha = model.layout().slices()["alpha"]
    truth_model = corpus_model(cfg, corpus.manifest) if val is not None else None
    t_start = time.perf_counter()
    for step in range(start, cfg.steps):
        t0 = time.perf_counter()
        b = training_batch(cfg, corpus, step, camera.width, rank, world)
        # Vertex samples from (seed, step, rank) as well: a resumed run repeats them exactly.
        decoder.sampler.reseed([cfg.seed, step, rank])
        _set_learning_rate(cfg, optimizer, step)
        weights = loss_weights(cfg, step) if cfg.network != "fml" else decoder.w
        if weights != decoder.w:
            progress(f"  step {step + 1}: loss weights {dataclasses.asdict(weights)}")
            decoder.w = weights
        images = torch.from_numpy(b["images"])
        nchw = images.permute(0, 3, 1, 2).contiguous()
        codes = net(nchw, frames) if cfg.network == "fml" else net(nchw)
        lm = (torch.from_numpy(b["landmarks"]), torch.from_numpy(b["confidence"])) \
            if cfg.landmarks else (None, None)
        if multilevel:
            final = step >= cfg.pretrain_steps
            if final != decoder.render_final:
                progress(f"  step {step + 1}: {'both levels' if final else 'base level'}")
                decoder.render_final = final
        loss = (decoder(codes, images, frames, *lm) if cfg.network == "fml" else
                decoder(codes, images, *lm)).mean()
        codes = codes.base if multilevel else codes
        if cfg.supervised_identity:
            loss = loss + cfg.supervised_identity * supervised_identity_loss(codes, b, alpha)
        if not torch.isfinite(loss):
            raise ConfigError(f"step {step}: the loss is not finite; lower the learning rate")
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        if world > 1:
            torch.distributed.all_reduce(loss.detach(), op=torch.distributed.ReduceOp.AVG)
        if rank == 0:
            rec = {"step": step + 1, "loss": float(loss.detach()),
                   "seconds": time.perf_counter() - t0}
            with open(log, "a") as f:
                f.write(json.dumps(rec) + "\n")
            if (step + 1) % max(1, cfg.steps // 20) == 0 or step + 1 == cfg.steps:
                progress(f"  step {step + 1}/{cfg.steps}: loss {rec['loss']:.4f} "
                         f"({rec['seconds'] * 1e3:.0f} ms)")
            if val is not None and ((step + 1) % cfg.validate_every == 0
                                    or step + 1 == cfg.steps):
                from .evaluate import evaluate

                res = evaluate(encoder, model, camera, val, cfg.val_images,
                               truth_model=truth_model)
                res["step"] = step + 1
                with open(out / "val.jsonl", "a") as f:
                    f.write(json.dumps(res) + "\n")
                progress(f"  validation at {step + 1}: {res['geometric_mm']:.2f} mm, "
                         f"photometric {res['photometric']:.4f}, {res['landmark_px']:.1f} px")
            if (step + 1) % cfg.checkpoint_every == 0 or step + 1 == cfg.steps:
                _save(ckpt, encoder, optimizer, step + 1, cfg, corpus.manifest)
    if rank == 0:
        plot_curves(out)
    summary = {"steps": cfg.steps, "seconds": time.perf_counter() - t_start,
               "checkpoint": str(ckpt), "world": world}
    if world > 1:
        torch.distributed.destroy_process_group()
    return summary


def plot_curves(out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    val = [json.loads(line) for line in (out / "val.jsonl").read_text().splitlines()] \
        if (out / "val.jsonl").is_file() else []
    fig, axes = plt.subplots(1, 2 if val else 1, figsize=(10 if val else 5, 3.5), dpi=110,
                             squeeze=False)
    axes[0, 0].plot([r["step"] for r in rows], [r["loss"] for r in rows], lw=0.8)
    axes[0, 0].set_xlabel("step")
    axes[0, 0].set_ylabel("training loss")
    if val:
        ax = axes[0, 1]
        ax.plot([v["step"] for v in val], [v["geometric_mm"] for v in val], marker="o",
                label="geometric (mm)")
        ax.plot([v["step"] for v in val], [v["landmark_px"] for v in val], marker="o",
                label="landmarks (px)")
        ax.set_xlabel("step")
        ax.legend()
    fig.tight_layout()
    with atomic_path(out / "curves.png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)
