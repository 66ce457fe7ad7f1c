"""StyleRig (thesis ch. 7): RigNet, a rig-like control of the pretrained face generator's faces
(`nets.generator`) by the face model's head pose, expression and scene light.

    train_rignet(RigConfig(out="rig", encoder=checkpoint))  # resumable; builds its corpus
    rig = load_rig("rig/checkpoint.pt")
    codes = rig.reader.read(z)                              # DFR: latent -> image -> code
    z_hat = rig.edit(z, targets, "pose")                    # the pose of `targets`

The pieces of Fig. 7.2, each a class or a function here:
- `GeneratorView`: the generator's 64x64 faces framed as the encoder's training images, by one
  fixed similarity (`data.framing.Framing` of the corpus's mean detected landmarks: the
  generator draws aligned faces, their centres within 2 % and sizes within 5 % of each other,
  benchmarks/results/generator_reading.json's corpus), differentiable, in linear RGB.
- `FaceReader`, the differentiable face reconstruction F: F(z) = encoder(view(G(z))), the
  MoFA encoder reading the generated *image*, as PIE (ch. 8.2.1) does, rather than the
  chapter's MLP on latents: an edit has to show in the image for the reader to see it.
- `RigNet` (ch. 7.5), one per component (pose, expression, light) as the chapter trains them:
  an encoder z (100) -> l (32) and a decoder [l, p] -> d (100), z_hat = z + d, p the target
  component standardised by the corpus's readings. The DCGAN has one latent vector where
  StyleGAN's W+ has 18, so one sub-vector. The chapter's decoder is linear ("linear"); the
  default "anchored" one is a perceptron that is the identity at the source's own reading
  (see `RigNet`; docs/notes/stylerig-log.md compares them).
- The losses (ch. 7.6, eq. 7.2), one function each, summed in `rig_loss`: `reconstruction_loss`
  (RigNet(w, F(w)) = w), `edit_loss` (the edited latent's reading of the component, in the
  target's parameters, re-rendered against the target's image) and `consistency_loss` (its
  other components, in the source's parameters, against the source's image), both ways round
  (Siamese). The re-rendering loss is MoFA's photometric + landmark terms without the prior
  (`nets.decoder.MoFADecoder`, eq. 7.1), weighted per component (`RigConfig`).

The chapter's mixing of up to 5 latents per training sample (W+'s resolutions) has no
counterpart in a single-vector latent and is left out. Guide: docs/stylerig.md.
"""

from __future__ import annotations

import dataclasses
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ..errors import ConfigError
from ..fileio import atomic_path, atomic_write_text
from .checkpoints import load_checkpoint, run_folder
from .generator import (
    DETECTION_UPSAMPLE,
    LATENT,
    SIZE,
    FaceGenerator,
    for_detection,
    load_generator,
)

# The semantic components (ch. 7.3) and the parts of the face model's code that hold them.
COMPONENTS = {"pose": "rotation", "expression": "delta", "light": "gamma"}
LATENT_CODE = 32  # l_i of the RigNet encoder (ch. 7.5)


def srgb_to_linear_torch(c: torch.Tensor) -> torch.Tensor:
    """`data.color.srgb_to_linear`, differentiable."""
    c = c.clamp(0.0, 1.0)
    return torch.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


class GeneratorView(nn.Module):
    """Generator output (B, 3, 64, 64) in [-1, 1] -> (B, H, W, 3) linear RGB in the encoder's
    frame (H = W = the encoder camera's size): bilinear resampling through one fixed
    `Framing` of the generator's pixels (pixel centres at +.5, as everywhere in mi_face)."""

    def __init__(self, framing, size: int):
        super().__init__()
        self.framing, self.size = framing, size
        centres = np.arange(size) + 0.5
        uu, vv = np.meshgrid(centres, centres)
        uv = framing.to_photo(np.stack([uu, vv], -1).reshape(-1, 2)).reshape(size, size, 2)
        # grid_sample's normalised coordinates (align_corners=False): -1 and 1 are the outer
        # edges of the generator's image
        grid = torch.from_numpy((2.0 * uv / SIZE - 1.0).astype(np.float32))
        self.register_buffer("grid", grid[None])

    def forward(self, generated: torch.Tensor) -> torch.Tensor:
        srgb = (generated + 1.0) / 2.0
        warped = nn.functional.grid_sample(srgb, self.grid.expand(len(srgb), -1, -1, -1),
                                           mode="bilinear", padding_mode="border",
                                           align_corners=False)
        return srgb_to_linear_torch(warped).permute(0, 2, 3, 1)

    def landmarks_to_view(self, upsampled_uv: np.ndarray) -> np.ndarray:
        """Landmarks (..., 2) detected on the 4x-upsampled generator image -> view pixels."""
        return self.framing.to_net(np.asarray(upsampled_uv) / DETECTION_UPSAMPLE)


class FaceReader(nn.Module):
    """The fixed differentiable face reconstruction: latents z (B, LATENT) -> the encoder's
    codes (B, size) of the generated faces (`read`), through `images` (B, H, W, 3), the faces
    as the encoder sees them. Generator and encoder are frozen (eval mode, no gradients to
    their weights); gradients flow to z."""

    def __init__(self, generator: FaceGenerator, encoder, model, camera, view: GeneratorView,
                 encoder_path: str = ""):
        super().__init__()
        self.generator, self.encoder, self.view = generator, encoder, view
        self.model, self.camera, self.encoder_path = model, camera, encoder_path
        self.layout = model.layout()
        for p in self.parameters():
            p.requires_grad_(False)
        self.eval()

    @classmethod
    def load(cls, encoder_checkpoint, framing=None) -> FaceReader:
        """The reader of a `mi-face train` MoFA checkpoint (a plain MoFA encoder: multi-level
        and FML networks change the model per face and are refused). Without `framing`, the
        view frames the mean face of the generator's prior (`default_framing`)."""
        from .encoders import Encoder as MoFAEncoder
        from .train import load_encoder

        net, model, camera, _ = load_encoder(encoder_checkpoint)
        if not isinstance(net, MoFAEncoder):
            raise ConfigError(f"{encoder_checkpoint}: StyleRig reads faces with a MoFA "
                              f"encoder, not a {type(net).__name__}")
        if camera.width != camera.height:
            raise ConfigError(f"{encoder_checkpoint}: the encoder's images are not square")
        generator = load_generator()
        if framing is None:
            framing = default_framing(generator, model, camera)
        return cls(generator, net, model, camera, GeneratorView(framing, camera.width),
                   str(encoder_checkpoint))

    def images(self, z: torch.Tensor) -> torch.Tensor:
        return self.view(self.generator(z))

    def read(self, z: torch.Tensor) -> torch.Tensor:
        return self.read_images(self.images(z))

    def read_images(self, images: torch.Tensor) -> torch.Tensor:
        """Codes (B, size) of view images (B, H, W, 3)."""
        return self.encoder(images.permute(0, 3, 1, 2).contiguous())


def detect_generated(generator: FaceGenerator, z: torch.Tensor, detector) -> list:
    """The detector's first face (or None) on each latent's face, read 4x upsampled (the
    detectors' smallest faces are larger than 64 px); coordinates of the upsampled image."""
    out = []
    for image in for_detection(generator(z)):
        faces = detector.detect(image)
        out.append(faces[0] if faces else None)
    return out


def default_framing(generator: FaceGenerator, model, camera, n: int = 64, seed: int = 0):
    """The framing of the mean detected landmarks of `n` prior latents (`seed`): the
    generator's faces are aligned, so one framing serves them all."""
    from ..data.framing import Framing
    from ..detect import detector
    from .generator import latents

    faces = [f for f in detect_generated(generator, latents(n, seed), detector("dlib")) if f]
    if len(faces) < n // 4:
        raise ConfigError(f"the detector found {len(faces)} of {n} generated faces; the "
                          "generator's faces cannot be framed")
    mean = np.mean([f.landmarks for f in faces], 0) / DETECTION_UPSAMPLE
    return Framing.of(model, camera, mean, np.ones(68, bool))


@dataclass(frozen=True)
class RigCorpus:
    """RigNet's training data (ch. 7.4): latents `z` (N, LATENT) whose faces the detector
    found, their 68 landmarks `landmarks` (N, 68, 2) in view pixels with `confidence` (N, 68),
    and the reader's codes `codes` (N, size) of their faces."""

    z: np.ndarray
    landmarks: np.ndarray
    confidence: np.ndarray
    codes: np.ndarray
    seed: int
    drawn: int  # latents drawn; those whose face the detector missed are left out

    def __len__(self) -> int:
        return len(self.z)

    def save(self, path) -> Path:
        path = Path(path)
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, z=self.z, landmarks=self.landmarks, confidence=self.confidence,
                     codes=self.codes, seed=self.seed, drawn=self.drawn)
        return path

    @classmethod
    def load(cls, path) -> RigCorpus:
        try:
            with np.load(path) as d:
                return cls(d["z"], d["landmarks"], d["confidence"], d["codes"],
                           int(d["seed"]), int(d["drawn"]))
        except (OSError, KeyError, ValueError) as e:
            raise ConfigError(f"{path}: not a RigNet corpus ({e})") from None


def build_rig_corpus(reader: FaceReader, n: int, seed: int = 0, detector_name: str = "dlib",
                     batch: int = 64, progress=None) -> RigCorpus:
    """`n` prior latents from `seed` (`generator.latents`), the detector's landmarks on their
    faces and the reader's codes; latents whose face the detector misses are dropped."""
    from ..detect import detector
    from .generator import latents

    if n < 2:
        raise ConfigError(f"a RigNet corpus needs at least 2 latents, got {n}")
    det = detector(detector_name)
    z_all = latents(n, seed)
    keep, lms, confs, codes = [], [], [], []
    for start in range(0, n, batch):
        z = z_all[start:start + batch]
        faces = detect_generated(reader.generator, z, det)
        with torch.no_grad():
            c = reader.read(z).double().numpy()
        for k, face in enumerate(faces):
            if face is None:
                continue
            keep.append(start + k)
            lms.append(reader.view.landmarks_to_view(face.landmarks))
            confs.append(face.confidence)
            codes.append(c[k])
        if progress:
            progress(f"  corpus: {min(start + batch, n)}/{n} latents, {len(keep)} faces found")
    if len(keep) < 2:
        raise ConfigError(f"the detector found {len(keep)} of {n} generated faces")
    return RigCorpus(z_all[keep].numpy(), np.array(lms, np.float32),
                     np.array(confs, np.float32), np.array(codes), seed, n)


class Controls:
    """RigNet's inputs p: each component's part of a code, standardised by the corpus's
    readings (the chapter transforms the parameters before the network too)."""

    def __init__(self, layout, mean: np.ndarray, std: np.ndarray):
        s = layout.slices()
        self.layout = layout
        self.parts = {name: s[part] for name, part in COMPONENTS.items()}
        self.mean = torch.as_tensor(mean, dtype=torch.float32)
        self.std = torch.as_tensor(std, dtype=torch.float32)
        offsets = np.cumsum([0] + [sl.stop - sl.start for sl in self.parts.values()])
        self.blocks = {name: slice(int(a), int(b)) for name, a, b in
                       zip(self.parts, offsets[:-1], offsets[1:], strict=True)}

    @classmethod
    def of_corpus(cls, layout, codes: np.ndarray) -> Controls:
        cols = np.concatenate([np.arange(s.start, s.stop) for s in
                               (layout.slices()[p] for p in COMPONENTS.values())])
        values = np.asarray(codes)[:, cols]
        return cls(layout, values.mean(0), np.maximum(values.std(0), 1e-6))

    def size(self, name: str) -> int:
        return self.blocks[name].stop - self.blocks[name].start

    def __call__(self, codes: torch.Tensor, name: str) -> torch.Tensor:
        """Codes (B, size) -> the standardised controls (B, k) of component `name`."""
        b = self.blocks[name]
        return (codes[:, self.parts[name]] - self.mean[b]) / self.std[b]


def with_component(codes: torch.Tensor, other: torch.Tensor, part: slice) -> torch.Tensor:
    """[codes^tau-bar, other^tau] (table 8.1): `codes` with the columns `part` from `other`."""
    out = codes.clone()
    out[:, part] = other[:, part]
    return out


RIGNETS = ("linear", "anchored")


class RigNet(nn.Module):
    """z (B, LATENT), target controls p (B, P) and the source's own controls p_w (B, P) ->
    z_hat (B, LATENT).

    - "linear" (ch. 7.5): z_hat = z + D [E z, p], E and D linear (p_w is not read);
    - "anchored": z_hat = z + g([E z, p]) - g([E z, p_w]), g a two-layer perceptron (ELU):
      RigNet(w, F(w)) = w holds by construction, where the linear network can only approach
      it (the reader is not linear in z), and the edit still depends on w, which ch. 7.7.5
      found that a network steering by the parameters' change alone needs.
    Both start at the identity map (D's, g's last layer's weights zero)."""

    def __init__(self, controls: int, kind: str = "linear", hidden: int = 256,
                 latent: int = LATENT, code: int = LATENT_CODE):
        super().__init__()
        if kind not in RIGNETS:
            raise ConfigError(f"unknown RigNet {kind!r}; choose {', '.join(RIGNETS)}")
        self.kind = kind
        self.encode = nn.Linear(latent, code)
        last = nn.Linear(code + controls if kind == "linear" else hidden, latent)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.decode = last if kind == "linear" else \
            nn.Sequential(nn.Linear(code + controls, hidden), nn.ELU(), last)

    def forward(self, z: torch.Tensor, p: torch.Tensor,
                p_source: torch.Tensor | None = None) -> torch.Tensor:
        l = self.encode(z)
        d = self.decode(torch.cat([l, p], 1))
        if self.kind == "anchored":
            if p_source is None:
                raise ConfigError("an anchored RigNet needs the source's own controls")
            d = d - self.decode(torch.cat([l, p_source], 1))
        return z + d


@dataclass(frozen=True)
class RigConfig:
    """A RigNet training run. Weights: `rec` on the reconstruction loss (the chapter sums the
    three unweighted, its re-rendering loss being a sum of squares over pixels where mi_face's
    is a mean over vertices: `rec` restores their balance); `photo` and `land`, per component,
    the re-rendering loss's. Pose and expression keep the encoder's training weights (0.15,
    10) with the expression's landmarks weighed up by ch. 7.7.1's ratio (100 / 17.5). Light
    shows in the photometric term only, and at those weights a face's light swapped for
    another's raises its re-rendering loss by 2.5 %, too little to steer by
    (docs/notes/stylerig-log.md): its photometric weight is raised and its landmarks' lowered
    (the chapter's light network also has the lowest landmark weight)."""

    out: str = "rig_out"
    encoder: str = ""  # the reader's MoFA checkpoint
    corpus: str = ""  # a RigCorpus .npz (default: out/corpus.npz, built on first use)
    corpus_size: int = 512
    corpus_seed: int = 0
    steps: int = 600
    batch_size: int = 4  # (w, v) pairs per step; each edits all components both ways
    lr: float = 1e-3  # Adam (the chapter: AdaDelta at 0.01)
    rec: float = 1.0
    keep: float = 0.1  # the reading-space consistency term (`keep_loss`; 0: the chapter's)
    photo: dict = field(default_factory=lambda: {"pose": 0.15, "expression": 0.15,
                                                 "light": 5.0})
    land: dict = field(default_factory=lambda: {"pose": 10.0, "expression": 57.1,
                                                "light": 1.0})
    samples: int = 2000  # vertices per re-rendering
    checkpoint_every: int = 50
    seed: int = 0
    network: str = "anchored"  # or "linear" (the chapter's), see RigNet
    hidden: int = 256  # the anchored network's hidden layer

    def check(self) -> None:
        if self.network not in RIGNETS:
            raise ConfigError(f"RigNet training: network is one of {', '.join(RIGNETS)}")
        for name in ("steps", "batch_size", "corpus_size", "checkpoint_every", "samples"):
            if getattr(self, name) < 1:
                raise ConfigError(f"RigNet training: {name} must be at least 1")
        for name in ("photo", "land"):
            if set(getattr(self, name)) != set(COMPONENTS):
                raise ConfigError(f"RigNet training: {name} needs a weight for each of "
                                  f"{', '.join(COMPONENTS)}")
        weights = [self.rec, self.keep, *self.photo.values(), *self.land.values()]
        if not self.lr > 0 or not all(np.isfinite(w) and w >= 0 for w in weights):
            raise ConfigError("RigNet training: lr must be positive and weights non-negative")


class RigLoss:
    """The re-rendering loss (eq. 7.1) of each component: a MoFA decoder with the
    component's photometric and landmark weights (`RigConfig`), without the prior."""

    def __init__(self, cfg: RigConfig, model, camera):
        from ..losses import LossWeights
        from .decoder import MoFADecoder

        self.render = {name: MoFADecoder(model, camera, LossWeights(
            photo=cfg.photo[name], land=cfg.land[name], reg=0.0), cfg.samples, seed=cfg.seed)
            for name in COMPONENTS}

    def reseed(self, key) -> None:
        for k, dec in enumerate(self.render.values()):
            dec.sampler.reseed([*key, k])

    def __call__(self, name: str, codes, images, landmarks, confidence) -> torch.Tensor:
        """(B,) L_render of codes (B, size) against images (B, H, W, 3) and landmarks."""
        return self.render[name](codes, images, landmarks, confidence)


def reconstruction_loss(rig: RigNet, z: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """L_rec (ch. 7.6): (B,) ||RigNet(w, F(w)) - w||^2 for the controls p = F(w) (zero for an
    anchored RigNet)."""
    return ((rig(z, p, p) - z) ** 2).sum(1)


def edit_loss(loss: RigLoss, name: str, part: slice, edited: torch.Tensor, target: dict):
    """L_edit = L_render(I_v, p_edit), p_edit = [p_v^tau-bar, p_hat^tau]: the edited latent's
    reading `edited` of the component, in the target's code, against the target's image."""
    p_edit = with_component(target["codes"], edited, part)
    return loss(name, p_edit, target["images"], target["landmarks"], target["confidence"])


def consistency_loss(loss: RigLoss, name: str, part: slice, edited: torch.Tensor,
                     source: dict):
    """L_consist = L_render(I_w, p_consist), p_consist = [p_hat^tau-bar, p_w^tau]: the edited
    latent's reading of everything but the component, against the source's image."""
    p_consist = with_component(edited, source["codes"], part)
    return loss(name, p_consist, source["images"], source["landmarks"], source["confidence"])


def rig_networks(controls: Controls, cfg: RigConfig) -> nn.ModuleDict:
    """One RigNet per component (ch. 7.5: pose, expression, light), each reading its own."""
    return nn.ModuleDict({name: RigNet(controls.size(name), cfg.network, cfg.hidden)
                          for name in COMPONENTS})


KEPT_GROUPS = ("identity", "beta", "rotation", "translation", "delta", "gamma")


class KeepScale:
    """The units of `keep_loss`: per group of a code (the identity shape, reflectance, each
    component, translation), the mean squared difference between two corpus faces, so that
    a group swapped for another face's costs 1. The identity is measured as its neutral mesh
    (the mean squared vertex distance, mm^2, through the basis's Gram matrix), not by its
    coefficients, which the reader leaves near zero in its trailing modes."""

    def __init__(self, model, codes: np.ndarray):
        s = model.layout().slices()
        B = np.asarray(model.id_basis, np.float64).reshape(model.n_id, -1, 3)
        self.gram = torch.from_numpy(np.einsum("knd,lnd->kl", B, B) / B.shape[1]).float()
        self.slices = {g: s["alpha" if g == "identity" else g] for g in KEPT_GROUPS}
        var = np.asarray(codes, np.float64).var(0)
        cov = np.cov(np.asarray(codes)[:, s["alpha"]], rowvar=False)
        self.norm = {g: max(2 * float(var[sl].sum()), 1e-12) for g, sl in self.slices.items()}
        self.norm["identity"] = max(2 * float(np.trace(self.gram.double().numpy() @ cov)),
                                    1e-12)

    def group(self, name: str, d: torch.Tensor) -> torch.Tensor:
        """(B,) the squared size of the change d (B, size) of group `name`, in its units."""
        x = d[:, self.slices[name]]
        sq = ((x @ self.gram) * x).sum(1) if name == "identity" else (x ** 2).sum(1)
        return sq / self.norm[name]


def keep_loss(edited: torch.Tensor, source_codes: torch.Tensor, component: str,
              scale: KeepScale) -> torch.Tensor:
    """L_keep (not the chapter's): (B,) how far the edited latent's reading moved from the
    source's in every group but the edited component's (`KeepScale`'s units). The re-rendering
    consistency loss barely sees what it must keep: an identity shape moved by half the faces'
    spread shifts the landmarks by about 2 px of 240, under 2 % of a typical edit loss
    (docs/notes/stylerig-log.md)."""
    d = edited - source_codes
    edited_part = COMPONENTS[component]
    return sum(scale.group(g, d) for g in KEPT_GROUPS if g != edited_part)


def rig_loss(nets: nn.ModuleDict, reader: FaceReader, controls: Controls, loss: RigLoss,
             cfg: RigConfig, w: dict, v: dict,
             scale: KeepScale | None = None) -> tuple[torch.Tensor, dict]:
    """L_total (eq. 7.2) of a batch of pairs (w, v) (dicts of `z`, `codes`, `images`,
    `landmarks`, `confidence`), summed over the components' networks: each component of v
    injected into w and of w into v (the Siamese towers share the network), plus `cfg.keep`
    times `keep_loss` (in the corpus's units `scale`); returns the loss and its terms."""
    if cfg.keep and scale is None:
        raise ConfigError("the keep term needs the corpus's units (KeepScale)")
    terms = {"rec": 0.0, "edit": 0.0, "consist": 0.0, "keep": 0.0}
    total = torch.zeros(())
    pairs = ((w, v), (v, w))
    for name, part in controls.parts.items():
        net = nets[name]
        for source, target in pairs:
            p_source = controls(source["codes"], name)
            rec = reconstruction_loss(net, source["z"], p_source).mean()
            edited = reader.read(net(source["z"], controls(target["codes"], name), p_source))
            e = edit_loss(loss, name, part, edited, target).mean()
            c = consistency_loss(loss, name, part, edited, source).mean()
            total = total + cfg.rec * rec + e + c
            if cfg.keep:
                k = keep_loss(edited, source["codes"], name, scale).mean()
                total = total + cfg.keep * k
                terms["keep"] += float(k.detach())
            terms["rec"] += float(rec.detach())
            terms["edit"] += float(e.detach())
            terms["consist"] += float(c.detach())
    return total, terms


def corpus_batch(reader: FaceReader, corpus: RigCorpus, rows: np.ndarray) -> dict:
    """The tensors of corpus rows: latents, readings, view images (regenerated, no
    gradient), landmarks and confidences."""
    z = torch.from_numpy(corpus.z[rows]).float()
    with torch.no_grad():
        images = reader.images(z)
    return {"z": z, "codes": torch.from_numpy(corpus.codes[rows]).float(), "images": images,
            "landmarks": torch.from_numpy(corpus.landmarks[rows]).float(),
            "confidence": torch.from_numpy(corpus.confidence[rows]).float()}


@dataclass
class Rig:
    """Trained RigNets (one per component) with their reader and input standardisation:
    `edit(z, codes, component)` -> edited latents."""

    nets: nn.ModuleDict
    reader: FaceReader
    controls: Controls
    config: RigConfig = field(default_factory=RigConfig)
    faces: RigCorpus | None = None  # some of the training corpus (PIE's faces v)

    def edit(self, z: torch.Tensor, codes: torch.Tensor, component: str,
             source_codes: torch.Tensor | None = None) -> torch.Tensor:
        """Latents (B, LATENT) whose faces take the `component` (pose, expression or light)
        of `codes` (B, size); an anchored RigNet also reads the latents' own faces
        (`source_codes`, read here when not given)."""
        if component not in self.nets:
            raise ConfigError(f"unknown component {component!r}; choose "
                              f"{', '.join(COMPONENTS)}")
        net = self.nets[component]
        source = None
        if net.kind == "anchored":
            source = self.controls(self.reader.read(z) if source_codes is None
                                   else source_codes, component)
        return net(z, self.controls(codes, component), source)


KEPT_FACES = 64  # corpus faces a checkpoint carries for PIE


def _save(path: Path, rig: nn.ModuleDict, optimizer, step: int, cfg: RigConfig, controls: Controls,
          reader: FaceReader, corpus: RigCorpus) -> None:
    k = min(KEPT_FACES, len(corpus))
    faces = {name: torch.from_numpy(np.ascontiguousarray(getattr(corpus, name)[:k]))
             for name in ("z", "landmarks", "confidence", "codes")}
    state = {"rignet": rig.state_dict(), "optimizer": optimizer.state_dict(), "step": step,
             "config": dataclasses.asdict(cfg), "controls_mean": controls.mean,
             "controls_std": controls.std, "encoder": reader.encoder_path,
             "framing": framing_state(reader.view.framing), "faces": faces,
             "faces_seed": corpus.seed, "torch_rng": torch.get_rng_state()}
    with atomic_path(path) as tmp:
        torch.save(state, tmp)


def framing_state(framing) -> dict:
    return {"scale": float(framing.scale), "photo_centre": [float(v) for v in
                                                            framing.photo_centre],
            "net_centre": [float(v) for v in framing.net_centre]}


def framing_from_state(state: dict):
    from ..data.framing import Framing

    return Framing(state["scale"], np.array(state["photo_centre"]),
                   np.array(state["net_centre"]))


def train_rignet(cfg: RigConfig, resume: bool = False, overwrite: bool = False,
                 progress=print) -> dict:
    """Train (or with `resume` continue) the RigNet of `cfg` in `cfg.out`: the corpus is
    built on first use (cfg.out/corpus.npz) unless `cfg.corpus` names one; the checkpoint
    is written atomically every `checkpoint_every` steps and a resumed run repeats the same
    batches."""
    cfg.check()
    if not cfg.encoder:
        raise ConfigError("RigNet training needs the reader's encoder checkpoint (encoder=)")
    with run_folder(cfg.out, resume, overwrite, "RigNet run"):
        return _train(cfg, resume, progress)


def _train(cfg: RigConfig, resume: bool, progress) -> dict:
    from .threads import configure
    from .train import _keep_records_up_to

    configure()
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    ckpt = out / "checkpoint.pt"
    state = load_checkpoint(ckpt) if resume and ckpt.is_file() else None
    framing = framing_from_state(state["framing"]) if state else None
    reader = FaceReader.load(cfg.encoder, framing)
    corpus_path = Path(cfg.corpus) if cfg.corpus else out / "corpus.npz"
    if corpus_path.is_file():
        corpus = RigCorpus.load(corpus_path)
    elif cfg.corpus:
        raise ConfigError(f"{corpus_path}: no such RigNet corpus")
    else:
        progress(f"building the corpus of {cfg.corpus_size} latents -> {corpus_path}")
        corpus = build_rig_corpus(reader, cfg.corpus_size, cfg.corpus_seed, progress=progress)
        corpus.save(corpus_path)
    if corpus.codes.shape[1] != reader.layout.size:
        raise ConfigError(f"{corpus_path}: its codes are not the encoder's (another model)")
    controls = Controls(reader.layout, state["controls_mean"].numpy(),
                        state["controls_std"].numpy()) if state else \
        Controls.of_corpus(reader.layout, corpus.codes)
    torch.manual_seed(cfg.seed)  # the networks' initial weights follow the run's seed
    rig = rig_networks(controls, cfg)
    optimizer = torch.optim.Adam(rig.parameters(), lr=cfg.lr)
    start = 0
    if state:
        rig.load_state_dict(state["rignet"])
        optimizer.load_state_dict(state["optimizer"])
        torch.set_rng_state(state["torch_rng"])
        start = state["step"]
        progress(f"resumed from {ckpt} at step {start}")
    atomic_write_text(out / "config.json", json.dumps(dataclasses.asdict(cfg), indent=1))
    loss = RigLoss(cfg, reader.model, reader.camera)
    scale = KeepScale(reader.model, corpus.codes)
    log = out / "log.jsonl"
    _keep_records_up_to(log, start)  # a killed run logged steps its checkpoint lacks
    t_start = time.perf_counter()
    for step in range(start, cfg.steps):
        t0 = time.perf_counter()
        rng = np.random.default_rng([cfg.seed, step])
        rows = rng.choice(len(corpus), 2 * cfg.batch_size, replace=len(corpus) < 2 *
                          cfg.batch_size)
        w = corpus_batch(reader, corpus, rows[:cfg.batch_size])
        v = corpus_batch(reader, corpus, rows[cfg.batch_size:])
        loss.reseed([cfg.seed, step])
        total, terms = rig_loss(rig, reader, controls, loss, cfg, w, v, scale)
        if not torch.isfinite(total):
            raise ConfigError(f"step {step}: the RigNet loss is not finite; lower lr")
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        rec = {"step": step + 1, "loss": float(total.detach()), **terms,
               "seconds": time.perf_counter() - t0}
        with open(log, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if (step + 1) % max(1, cfg.steps // 20) == 0 or step + 1 == cfg.steps:
            progress(f"  step {step + 1}/{cfg.steps}: loss {rec['loss']:.4f} (rec "
                     f"{terms['rec']:.3f}, edit {terms['edit']:.4f}, consist "
                     f"{terms['consist']:.4f}, keep {terms['keep']:.3f}; "
                     f"{rec['seconds'] * 1e3:.0f} ms)")
        if (step + 1) % cfg.checkpoint_every == 0 or step + 1 == cfg.steps:
            _save(ckpt, rig, optimizer, step + 1, cfg, controls, reader, corpus)
    return {"steps": cfg.steps, "seconds": time.perf_counter() - t_start,
            "checkpoint": str(ckpt), "corpus": len(corpus)}


def load_rig(path, encoder: str | None = None) -> Rig:
    """A trained RigNet and its reader: the encoder the run trained through (its path as
    given to the run, else the file of that name beside the checkpoint), or `encoder`."""
    state = load_checkpoint(path, "RigNet checkpoint")
    if "rignet" not in state:
        raise ConfigError(f"{path}: not a RigNet checkpoint")
    cfg = RigConfig(**state["config"])
    if encoder is None:
        encoder = Path(state["encoder"])
        if not encoder.is_file() and (Path(path).parent / encoder.name).is_file():
            encoder = Path(path).parent / encoder.name
    reader = FaceReader.load(encoder, framing_from_state(state["framing"]))
    controls = Controls(reader.layout, state["controls_mean"].numpy(),
                        state["controls_std"].numpy())
    net = rig_networks(controls, cfg)
    try:
        net.load_state_dict(state["rignet"])
    except RuntimeError:
        raise ConfigError(f"{path}: its RigNets do not fit the encoder's model") from None
    f = state["faces"]
    faces = RigCorpus(*(f[k].numpy() for k in ("z", "landmarks", "confidence", "codes")),
                      seed=int(state["faces_seed"]), drawn=len(f["z"]))
    return Rig(net.eval(), reader, controls, cfg, faces)
