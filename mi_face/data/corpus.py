"""A synthetic training corpus: path-traced faces with ground-truth codes, landmarks and masks.

Each image is a `data.synthetic` case (random face from the prior, pose, real or random SH
light, random background). `renderer="raster"` renders the faces with mi_face's own image
formation instead (the SH-Lambertian raster reference under the SH of the light), as the
thesis' synthetic experiment does: a corpus without the model error of the simplification,
and four times faster to render. Images are grouped in shards of `shard_size`; shard k is rendered
from its own seed (seed, k), so generation is deterministic, parallel over processes, and
resumable: an interrupted run leaves complete shards (written atomically) and continues with
the missing ones. The same settings with more images grow a corpus: its complete shards are
kept, and the result is the corpus a fresh run of the larger size renders.

With `frames` M > 1 (multi-frame data for FML, thesis ch. 6.2.1) the images come in groups of M
consecutive frames of one person: image i shows person i // M, all M with one identity and
albedo, each with its own pose, expression, light and background. Layout of a corpus folder:

    manifest.json          model, renderer, image size, spp, counts, frames, camera, seed
    shard_00000.npz        images (n, H, W, 3) float16 linear RGB, codes (n, size) float32,
                           landmarks (n, 68, 2), confidence (n, 68), masks (n, H, W) bool
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..errors import ConfigError, OutputError
from ..fileio import atomic_path, atomic_write_text, folder_lock, sigterm_interrupts

FORMAT = "mi_face.corpus"
RENDERERS = ("path", "raster")  # the `data.synthetic.make_case` kinds a corpus renders with


def shard_path(root: Path, k: int) -> Path:
    return root / f"shard_{k:05d}.npz"


def _render_shard(args) -> int:
    root, k, n, model_spec, size, spp, seed, use_envmaps, renderer, frames = args
    from ..camera import Camera
    from ..model.importers import load_model
    from ..resources import envmap_files
    from .synthetic import make_case

    model = load_model(model_spec)
    camera = Camera.from_fov(size, size, 25)
    envmaps = envmap_files() if use_envmaps else []
    rng = np.random.default_rng([seed, k])
    lay = model.layout()
    cases = []
    for _ in range(n // frames):
        person = None
        for _ in range(frames):
            cases.append(make_case(model, camera, rng, envmaps, kind=renderer, spp=spp,
                                   identity=person))
            person = person or (cases[-1].code.alpha, cases[-1].code.beta)
    out = shard_path(Path(root), k)
    with atomic_path(out) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, images=np.stack([c.image for c in cases]).astype(np.float16),
                     codes=np.stack([lay.join(c.code) for c in cases]).astype(np.float32),
                     landmarks=np.stack([c.landmarks for c in cases]).astype(np.float32),
                     confidence=np.stack([c.confidence for c in cases]).astype(np.float32),
                     masks=np.stack([c.mask for c in cases]))
    return k


def generate(out_dir, n_images: int, model_spec: str = "builtin", size: int = 240,
             spp: int = 64, shard_size: int = 32, seed: int = 0, workers: int = 1,
             envmaps: bool = True, renderer: str = "path", progress=print,
             frames: int = 1) -> dict:
    """Render (or complete) a corpus; returns its manifest. With `frames` M, `n_images`
    and `shard_size` must be multiples of M (a shard holds whole people)."""
    if n_images < 1 or size < 16 or spp < 1 or shard_size < 1 or workers < 1 or frames < 1:
        raise ConfigError("--images, --spp, --shard-size, --frames and --workers must be "
                          ">= 1, --size >= 16")
    if n_images % frames or shard_size % frames:
        raise ConfigError(f"--images ({n_images}) and --shard-size ({shard_size}) must be "
                          f"multiples of --frames ({frames})")
    if renderer not in RENDERERS:
        raise ConfigError(f"--renderer must be one of {', '.join(RENDERERS)}, not {renderer!r}")
    root = Path(out_dir)
    if root.exists() and not root.is_dir():
        raise OutputError(f"{root} is a file; a corpus is a folder")
    try:
        root.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise OutputError(f"cannot create {root}: {e.strerror}") from None
    with folder_lock(root):  # a second `mi-face corpus` into this folder fails at once
        return _generate(root, n_images, model_spec, size, spp, shard_size, seed, workers,
                         envmaps, renderer, progress, frames)


def _generate(root: Path, n_images, model_spec, size, spp, shard_size, seed, workers, envmaps,
              renderer, progress, frames) -> dict:
    manifest = {"format": FORMAT, "model": model_spec, "size": size, "spp": spp,
                "images": n_images, "shard_size": shard_size, "seed": seed,
                "fov_y_deg": 25.0, "envmaps": envmaps, "renderer": renderer, "frames": frames}
    mpath = root / "manifest.json"
    if mpath.is_file():
        # Older corpora: path traced, one frame per person.
        old = {"renderer": "path", "frames": 1, **json.loads(mpath.read_text())}
        # Everything but the count must agree: a larger count grows the corpus.
        if {k: old.get(k) for k in manifest if k != "images"} != \
                {k: v for k, v in manifest.items() if k != "images"}:
            raise ConfigError(f"{root} holds a corpus with other settings ({mpath}); choose "
                              "another folder or the same settings to resume")
    atomic_write_text(mpath, json.dumps(manifest, indent=1))
    n_shards = -(-n_images // shard_size)
    count = [min(shard_size, n_images - k * shard_size) for k in range(n_shards)]
    state = {k: _shard_state(shard_path(root, k), count[k]) for k in range(n_shards)}
    todo = [k for k, st in state.items() if st != "complete"]
    for k in todo:
        if state[k] == "damaged":
            progress(f"  {shard_path(root, k).name} is damaged (truncated or unreadable); "
                     "rendering it again")
    jobs = [(str(root), k, count[k], model_spec, size, spp, seed, envmaps, renderer, frames)
            for k in todo]
    done = n_shards - len(todo)
    progress(f"corpus {root}: {n_shards} shards, {done} already complete")
    if workers == 1:
        for j in jobs:
            _render_shard(j)
            done += 1
            progress(f"  shard {j[1]} done ({done}/{n_shards})")
    else:
        import multiprocessing as mp

        # A Pool, not an executor: leaving its block by an exception (Ctrl-C, or SIGTERM from a
        # batch system, see fileio.sigterm_interrupts) terminates the workers, where an executor
        # waits for every queued shard and a killed parent leaves its workers rendering on.
        with sigterm_interrupts(), mp.get_context("spawn").Pool(workers) as pool:
            for k in pool.imap_unordered(_render_shard, jobs):
                done += 1
                progress(f"  shard {k} done ({done}/{n_shards})")
    return manifest


def _shard_state(p: Path, n: int) -> str:
    """"complete" (a shard of n images; the last shard of a smaller corpus holds fewer),
    "missing" (absent, or the smaller last shard of a corpus being grown), or "damaged"
    (truncated or unreadable)."""
    if not p.is_file():
        return "missing"
    try:
        with np.load(p) as z:
            if not {"images", "codes", "landmarks", "confidence", "masks"} <= set(z.files):
                return "damaged"
            return "complete" if len(z["codes"]) == n else "missing"
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
        return "damaged"


def load_manifest(root) -> dict:
    p = Path(root) / "manifest.json"
    if not p.is_file():
        raise ConfigError(f"{root}: not a corpus folder (no manifest.json); generate one with "
                          "`mi-face corpus`")
    try:
        m = json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError):
        raise ConfigError(f"{p}: not readable JSON (damaged?); render the corpus again into "
                          "a new folder") from None
    if not isinstance(m, dict) or m.get("format") != FORMAT:
        raise ConfigError(f"{p}: not an mi_face corpus manifest")
    return m


class Corpus:
    """Random access to a corpus' images: loads shards on demand and keeps them in memory up to
    `cache_bytes` (then drops the oldest), so that training on a corpus that fits reads each
    shard once (random batches otherwise reload a shard almost every step)."""

    def __init__(self, root, cache_bytes: int = 4 << 30):
        self.root = Path(root)
        self.manifest = load_manifest(root)
        self.n = self.manifest["images"]
        self.shard = self.manifest["shard_size"]
        missing = [k for k in range(-(-self.n // self.shard))
                   if not shard_path(self.root, k).is_file()]
        if missing:
            raise ConfigError(f"{root}: {len(missing)} shards missing (e.g. shard {missing[0]}); "
                              "rerun `mi-face corpus` with the same settings to complete it")
        self._cache: dict[int, dict] = {}
        self.cache_bytes = cache_bytes

    def __len__(self) -> int:
        return self.n

    def _load(self, k: int) -> dict:
        if k not in self._cache:
            path = shard_path(self.root, k)
            try:
                with np.load(path, allow_pickle=False) as z:
                    shard = {name: z[name] for name in z.files}
                missing = {"images", "codes", "landmarks", "confidence", "masks"} - set(shard)
            except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile):
                missing = None
            if missing is None or missing:
                again = "build it again (mi-face corpus --photos)" if \
                    self.manifest.get("renderer") == "photos" else \
                    "rerun `mi-face corpus` with the same settings to render it again"
                raise ConfigError(f"{path} is damaged (truncated, unreadable or incomplete); "
                                  f"{again}")
            size = sum(a.nbytes for a in shard.values())
            while self._cache and size * (len(self._cache) + 1) > self.cache_bytes:
                self._cache.pop(next(iter(self._cache)))
            self._cache[k] = shard
        return self._cache[k]

    def preload(self) -> None:
        """Read every shard into the cache (as far as its budget holds them), so that the
        first batches cost no disk reads."""
        for k in range(-(-self.n // self.shard)):
            self._load(k)

    def get(self, indices) -> dict:
        """Batch of items: images (B, H, W, 3) float32, codes, landmarks, confidence, masks."""
        items = [self._load(i // self.shard) for i in indices]
        rows = [i % self.shard for i in indices]
        out = {}
        for key in ("images", "codes", "landmarks", "confidence", "masks"):
            out[key] = np.stack([it[key][r] for it, r in zip(items, rows, strict=True)])
        out["images"] = out["images"].astype(np.float32)
        return out


class Corpora:
    """Several corpora of one model, image size and field of view read as one (for example
    path-traced and raster images, or corpora rendered with other seeds): index i runs through
    the first corpus, then the next."""

    SAME = ("model", "size", "fov_y_deg")  # what a batch of them must share

    def __init__(self, roots, cache_bytes: int = 4 << 30):
        self.parts = [Corpus(r, cache_bytes) for r in roots]
        if not self.parts:
            raise ConfigError("no corpus given")
        self.manifest = self.parts[0].manifest
        for c in self.parts[1:]:
            other = [k for k in self.SAME if c.manifest[k] != self.manifest[k]]
            if other:
                raise ConfigError(f"{c.root}: another {', '.join(other)} than "
                                  f"{self.parts[0].root}; corpora trained on together must "
                                  "share the model, image size and field of view")
        self.offsets = np.cumsum([0] + [len(c) for c in self.parts])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def preload(self) -> None:
        for c in self.parts:
            c.preload()

    def get(self, indices) -> dict:
        """The batch `Corpus.get` returns, its items taken from whichever corpus holds them."""
        items = []
        for i in indices:
            k = int(np.searchsorted(self.offsets, i, side="right")) - 1
            items.append(self.parts[k].get([i - int(self.offsets[k])]))
        return {key: np.concatenate([it[key] for it in items]) for key in items[0]}
