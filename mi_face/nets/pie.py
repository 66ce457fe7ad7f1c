"""PIE (thesis ch. 8): a portrait embedded in the face generator's latent space so that RigNet
(`nets.stylerig`) can edit its head pose, expression and light.

    target = PortraitTarget.of(rig, image, face)           # the photo as the generator frames
    emb = embed(rig, target, rig_corpus, PIEConfig())      # hierarchical optimisation
    images = emb.images(rig), emb.edited(rig, codes)       # (B, 3, 64, 64) in [-1, 1]

The energy (eq. 8.6), one function per term, summed in `pie_energy`:
    E = E_syn + E_id + E_edit + E_inv + E_recog (+ E_prior)
- E_syn (eq. 8.7): the mean squared difference of the generated face and the photo (the
  generator's 64 x 64 frame) and of their perceptual features; VGG-16 does not install
  offline, so the features Phi are the MoFA encoder's backbone's on the reader's view.
- E_id (eq. 8.8): ||w - RigNet(w, theta(w))||^2, editing w to its own reading keeps it.
- E_edit (eq. 8.11) and E_inv (eq. 8.13): for a face v of RigNet's corpus and a component tau
  drawn each iteration, the edited latent's reading of tau in v's code re-rendered against
  v's face, and its other components in the photo's reading against the photo (MoFA's
  photometric + landmark terms, `stylerig.RigLoss`).
- E_recog (eq. 8.15): the identity recognised in the embedding's face and in its edit against
  the photo's. VGG-Face does not install offline either: Psi is the reader's identity (shape
  and reflectance coefficients, standardised by RigNet's corpus). The figures of merit use
  dlib's face recognition network instead (`detect.recognition`), which no term optimises.
- E_prior (not the chapter's): ||z||^2 / LATENT - 1 squared, holding z on the prior's typical
  shell (|z|^2 = LATENT), where StyleGAN's W space gets that from its mapping network.

Hierarchical optimisation (ch. 8.3.4): StyleGAN's W (one 512-vector) then W+ (18 of them).
The DCGAN's latent enters once, so its counterpart of W+ is z plus a free residual r on the
first block's features (512 x 4 x 4, `generator.FaceGenerator.coarse`): first z alone, then z
and r. An edit moves z through RigNet and keeps r. `PIEConfig(terms="synthesis",
hierarchical=False)` is the chapter's Image2StyleGAN baseline: synthesis only, directly in the
extended space.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..errors import ConfigError
from .generator import LATENT, SIZE
from .stylerig import COMPONENTS, Rig, RigCorpus, RigLoss, corpus_batch, with_component

MAX_PHOTO_PX = 1024  # photos are embedded from at most this many pixels a side


@dataclass(frozen=True)
class PIEConfig:
    """Iterations of the two stages, Adam's rate, and the weights of the energy's terms. The
    chapter's weights are for 1024^2 images summed in 0-255, where the synthesis and the
    modification terms come out of the same size; mi_face's are set to the same balance (on
    a portrait, at the end, synthesis 6.2 against edit, invariance and recognition 4.6: at a
    tenth of these synthesis weights the embedding reproduced the photo 6 dB worse,
    docs/notes/stylerig-log.md)."""

    latent_steps: int = 200  # stage 1: z (the chapter: 2000 in W)
    extended_steps: int = 100  # stage 2: z and the residual r (the chapter: 1000 in W+)
    lr: float = 0.05
    residual_lr: float = 0.01
    hierarchical: bool = True  # False: both stages' iterations in the extended space
    terms: str = "all"  # or "synthesis": E_syn (+ E_prior) only (Image2StyleGAN)
    pixel: float = 300.0
    perceptual: float = 30.0
    identity: float = 0.01
    edit: float = 1.0
    invariance: float = 1.0
    recognition: float = 0.05
    prior: float = 1.0
    edits_per_step: int = 2  # faces v drawn per iteration
    starts: int = 64  # prior latents tried as the start: the one whose face is nearest wins
    seed: int = 0

    def check(self) -> None:
        if self.latent_steps < 0 or self.extended_steps < 0 or \
                self.latent_steps + self.extended_steps < 1:
            raise ConfigError("PIE needs at least one iteration")
        if self.terms not in ("all", "synthesis"):
            raise ConfigError(f"PIE terms: 'all' or 'synthesis', not {self.terms!r}")
        if self.edits_per_step < 1 or self.starts < 1:
            raise ConfigError("PIE: edits_per_step and starts must be at least 1")


@dataclass(frozen=True)
class PortraitTarget:
    """A photo prepared for embedding: `generated` (1, 3, 64, 64) in [-1, 1], the face where
    the generator draws its faces (sRGB, the generator's encoding); `view` (1, H, W, 3) linear,
    the face as the reader sees it, with its `landmarks` (1, 68, 2) and `confidence`
    (1, 68) in view pixels; `codes` (1, size), the reader's reading of it."""

    generated: torch.Tensor
    view: torch.Tensor
    landmarks: torch.Tensor
    confidence: torch.Tensor
    codes: torch.Tensor

    @classmethod
    def of(cls, rig: Rig, image: np.ndarray, landmarks: np.ndarray,
           confidence: np.ndarray | None = None) -> PortraitTarget:
        """The target of a photo (H, W, 3) linear RGB and its 68 landmarks (68, 2) px: framed
        as the encoder frames a face (`data.framing.Framing`), then through the reader's view
        into the generator's frame."""
        from ..data.color import linear_to_srgb
        from ..data.framing import Framing
        from ..data.images import resample_square

        reader = rig.reader
        conf = np.ones(68) if confidence is None else np.asarray(confidence, np.float64)
        used = np.isfinite(landmarks).all(1) & (conf > 0)
        photo = Framing.of(reader.model, reader.camera, landmarks, used)
        gen = reader.view.framing  # generator pixels -> view pixels
        view = photo.crop(image, reader.camera)
        # the photo square whose corners land on the generator frame's corners
        corner = photo.to_photo(gen.to_net(np.zeros(2)))
        side = float(np.linalg.norm(photo.to_photo(gen.to_net(np.array([SIZE, 0.0]))) -
                                    corner))
        small = resample_square(image, corner, side, SIZE)
        generated = torch.from_numpy(2.0 * linear_to_srgb(np.clip(small, 0, 1)) - 1.0)
        vt = torch.from_numpy(view[None].astype(np.float32))
        with torch.no_grad():
            codes = reader.read_images(vt)
        return cls(generated.float().permute(2, 0, 1)[None], vt,
                   torch.from_numpy(photo.to_net(landmarks)[None].astype(np.float32)),
                   torch.from_numpy(conf[None].astype(np.float32)), codes)


@dataclass
class Embedding:
    """A latent z (1, LATENT) and the residual r (1, 512, 4, 4) on the generator's first
    block (zeros for an embedding in z alone)."""

    z: torch.Tensor
    residual: torch.Tensor

    def images(self, rig: Rig, z: torch.Tensor | None = None) -> torch.Tensor:
        """(B, 3, 64, 64) faces of latents z (default: the embedding's) with its residual."""
        g = rig.reader.generator
        z = self.z if z is None else z
        return g.from_coarse(g.coarse(z) + self.residual)

    def save(self, path, history: list | None = None) -> None:
        """The embedding (z, residual) and its iterations' energies, written atomically."""
        from ..fileio import atomic_path

        with atomic_path(path) as tmp:
            torch.save({"z": self.z, "residual": self.residual,
                        "history": history or []}, tmp)

    @classmethod
    def load(cls, path) -> Embedding:
        from .checkpoints import load_checkpoint

        state = load_checkpoint(path, "PIE embedding")
        if "z" not in state or "residual" not in state:
            raise ConfigError(f"{path}: not a PIE embedding")
        return cls(state["z"], state["residual"])

    def edited(self, rig: Rig, codes: torch.Tensor, component: str) -> torch.Tensor:
        """(B, 3, 64, 64) faces of the embedding edited to the `component` of codes
        (B, size)."""
        z = rig.edit(self.z.expand(len(codes), -1), codes, component)
        return self.images(rig, z)


def psi(rig: Rig, codes: torch.Tensor, scale: torch.Tensor) -> torch.Tensor:
    """The identity features of readings (B, size): shape and reflectance coefficients over
    their spread in RigNet's corpus."""
    s = rig.reader.layout.slices()
    return torch.cat([codes[:, s["alpha"]], codes[:, s["beta"]]], 1) / scale


def synthesis_energy(rig: Rig, cfg: PIEConfig, generated: torch.Tensor,
                     target: PortraitTarget) -> torch.Tensor:
    """E_syn (eq. 8.7): pixel and perceptual differences of the face and the photo."""
    pixel = ((generated - target.generated) ** 2).mean()
    reader = rig.reader
    f = reader.encoder.features(reader.view(generated).permute(0, 3, 1, 2))
    with torch.no_grad():
        f0 = reader.encoder.features(target.view.permute(0, 3, 1, 2))
    return cfg.pixel * pixel + cfg.perceptual * ((f - f0) ** 2).mean()


def identity_energy(rig: Rig, z: torch.Tensor, codes: torch.Tensor,
                    component: str) -> torch.Tensor:
    """E_id (eq. 8.8): ||w - RigNet(w, theta^tau(w))||^2 for the reading `codes` of w's face
    (zero for an anchored RigNet, which is the identity there by construction)."""
    return ((z - rig.edit(z, codes, component, codes)) ** 2).sum()


def prior_energy(z: torch.Tensor) -> torch.Tensor:
    """E_prior: (|z|^2 / LATENT - 1)^2, zero on the prior's typical shell."""
    return ((z ** 2).sum(1) / LATENT - 1.0).pow(2).sum()


def pie_energy(rig: Rig, cfg: PIEConfig, emb: Embedding, target: PortraitTarget,
               loss: RigLoss, v: dict, component: str, scale: torch.Tensor):
    """E (eq. 8.6) of the embedding for faces v (a `stylerig.corpus_batch`) and one
    component; returns the total and its terms."""
    generated = emb.images(rig)
    terms = {"syn": synthesis_energy(rig, cfg, generated, target),
             "prior": cfg.prior * prior_energy(emb.z)}
    if cfg.terms == "all":
        reader = rig.reader
        codes = reader.read_images(reader.view(generated))
        part = reader.layout.slices()[COMPONENTS[component]]
        n = len(v["z"])
        # RigNet's target: the embedding's own reading with the component of each v
        targets = with_component(codes.expand(n, -1), v["codes"], part)
        edited_z = rig.edit(emb.z.expand(n, -1), targets, component, codes.expand(n, -1))
        edited = reader.read_images(reader.view(emb.images(rig, edited_z)))
        photo = {"codes": target.codes.expand(n, -1), "images": target.view.expand(n, -1, -1, -1),
                 "landmarks": target.landmarks.expand(n, -1, -1),
                 "confidence": target.confidence.expand(n, -1)}
        p_edit = with_component(v["codes"], edited, part)
        p_inv = with_component(edited, photo["codes"], part)
        terms["id"] = cfg.identity * identity_energy(rig, emb.z, codes, component)
        terms["edit"] = cfg.edit * loss(component, p_edit, v["images"], v["landmarks"],
                                        v["confidence"]).mean()
        terms["inv"] = cfg.invariance * loss(component, p_inv, photo["images"],
                                             photo["landmarks"], photo["confidence"]).mean()
        psi0 = psi(rig, target.codes, scale)
        terms["recog"] = cfg.recognition * (((psi(rig, codes, scale) - psi0) ** 2).sum() +
                                            ((psi(rig, edited, scale) - psi0) ** 2).sum(1).mean())
    total = sum(terms.values())
    return total, {k: float(t.detach()) for k, t in terms.items()}


def embed(rig: Rig, target: PortraitTarget, corpus: RigCorpus, cfg: PIEConfig = PIEConfig(),
          progress=None) -> tuple[Embedding, list[dict]]:
    """The embedding of `target` (see the module docstring) and each iteration's terms."""
    cfg.check()
    for p in rig.nets.parameters():
        p.requires_grad_(False)
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    s = rig.reader.layout.slices()
    ident = np.concatenate([corpus.codes[:, s["alpha"]], corpus.codes[:, s["beta"]]], 1)
    scale = torch.from_numpy(np.maximum(ident.std(0), 1e-6)).float()
    loss = RigLoss(rig.config, rig.reader.model, rig.reader.camera)
    emb = Embedding(best_start(rig, cfg, target), torch.zeros(1, *_coarse_shape(rig)))
    stages = [("latent", cfg.latent_steps), ("extended", cfg.extended_steps)] \
        if cfg.hierarchical else [("extended", cfg.latent_steps + cfg.extended_steps)]
    history, step = [], 0
    names = list(COMPONENTS)
    for stage, steps in stages:
        emb.z.requires_grad_(True)
        groups = [{"params": [emb.z], "lr": cfg.lr}]
        if stage == "extended":
            emb.residual.requires_grad_(True)
            groups.append({"params": [emb.residual], "lr": cfg.residual_lr})
        opt = torch.optim.Adam(groups)
        for _ in range(steps):
            rows = rng.choice(len(corpus), cfg.edits_per_step, replace=False)
            component = names[rng.integers(len(names))]
            loss.reseed([cfg.seed, step])
            v = corpus_batch(rig.reader, corpus, rows)
            total, terms = pie_energy(rig, cfg, emb, target, loss, v, component, scale)
            if not torch.isfinite(total):
                raise ConfigError(f"PIE iteration {step}: the energy is not finite")
            opt.zero_grad()
            total.backward()
            opt.step()
            history.append({"step": step + 1, "stage": stage, "component": component,
                            "energy": float(total.detach()), **terms})
            step += 1
            if progress and step % 50 == 0:
                progress(f"  PIE {stage} {step}: E {float(total.detach()):.4f}")
    return Embedding(emb.z.detach(), emb.residual.detach()), history


def best_start(rig: Rig, cfg: PIEConfig, target: PortraitTarget) -> torch.Tensor:
    """(1, LATENT): of `cfg.starts` prior latents (seed `cfg.seed`), the one whose face has
    the lowest synthesis energy (the DCGAN's z = 0, off the prior's typical shell, draws no
    face to start from)."""
    from .generator import latents

    z = latents(cfg.starts, cfg.seed)
    with torch.no_grad():
        e = torch.stack([synthesis_energy(rig, cfg, rig.reader.generator(z[k:k + 1]), target)
                         for k in range(len(z))])
    return z[int(e.argmin())][None].clone()


def _coarse_shape(rig: Rig) -> tuple[int, ...]:
    with torch.no_grad():
        return tuple(rig.reader.generator.coarse(torch.zeros(1, LATENT)).shape[1:])


def embed_photo(rig: Rig, image_path, face: int = 0, steps: tuple | None = None,
                cfg: PIEConfig = PIEConfig(), progress=None):
    """PIE on a photo file: its face `face` (0 = the largest) found by dlib, embedded with
    `cfg` (its two stages' iterations replaced by `steps`); returns the embedding, the
    target and the iterations' energies."""
    import dataclasses

    from ..data.images import read_image_bounded
    from ..detect import detector

    if steps is not None:
        cfg = dataclasses.replace(cfg, latent_steps=steps[0], extended_steps=steps[1])
    cfg.check()
    image, _ = read_image_bounded(image_path, MAX_PHOTO_PX)
    faces = detector("dlib").detect(image)
    if not faces:
        raise ConfigError(f"{image_path}: no face found")
    if not 0 <= face < len(faces):
        raise ConfigError(f"{image_path}: face {face} asked for, {len(faces)} found")
    target = PortraitTarget.of(rig, image, faces[face].landmarks, faces[face].confidence)
    if rig.faces is None:
        raise ConfigError("the RigNet checkpoint carries no corpus faces for PIE")
    emb, history = embed(rig, target, rig.faces, cfg, progress)
    return emb, target, history
