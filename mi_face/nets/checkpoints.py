"""Checkpoints read safely (tensors and plain containers only), and run folders that are not
replaced without being asked.

A checkpoint from elsewhere must not run code on the user's machine. `torch.load` with
`weights_only=True` unpickles tensors, dicts, lists, tuples, strings and numbers and refuses
every other global (a crafted file's `__reduce__` never runs); mi_face's checkpoints hold
nothing else (configs as plain dicts, arrays as tensors).
"""

from __future__ import annotations

import contextlib
import pickle
from pathlib import Path

import numpy as np
import torch

from ..errors import ConfigError
from ..fileio import folder_lock, writable_parent

_NUMPY_SCALARS = [np._core.multiarray.scalar, np.dtype,
                  *(type(np.dtype(t)) for t in (np.float64, np.float32, np.int64, np.bool_))]


def load_checkpoint(path, kind: str = "checkpoint") -> dict:
    """The dict saved at `path`; one `ConfigError` line for a missing, corrupt or unsafe file."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: no such {kind}")
    try:
        # numpy scalars (earlier runs stored learning rates as numpy floats) are plain values
        with torch.serialization.safe_globals(_NUMPY_SCALARS):
            state = torch.load(p, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        text = str(e).lower()
        if "unsupported global" in text or "blocked" in text:  # the allowlist refused a global
            raise ConfigError(f"{p}: refused: this {kind} holds Python objects besides tensors "
                              "and plain values, which could run code when loaded") from None
        raise ConfigError(f"{p}: not a readable {kind} (corrupt or not a checkpoint)") from None
    except Exception as e:  # noqa: BLE001 - torch raises many types for corrupt files
        raise ConfigError(f"{p}: not a readable {kind} ({str(e).splitlines()[0]})") from None
    if not isinstance(state, dict):
        raise ConfigError(f"{p}: not a {kind} (a {type(state).__name__}, not a dict)")
    return state


# What a training run writes into its folder: a fresh run refuses a folder that holds any.
RUN_FILES = ("checkpoint.pt", "log.jsonl", "config.json", "metrics.json")


def check_run_folder(out: Path, resume: bool, overwrite: bool, kind: str) -> None:
    """Refuse to start a fresh run over a folder that holds one, unless asked: `--resume`
    continues it, `--overwrite` starts it over."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out} is a file; the run's output must be a folder")
    held = [n for n in RUN_FILES if (out / n).exists()]
    if held and not resume and not overwrite:
        raise ConfigError(f"{out} holds a {kind} ({', '.join(held)}); pass --resume to continue "
                          "it or --overwrite to start it over")
    writable_parent(out)


@contextlib.contextmanager
def run_folder(out, resume: bool, overwrite: bool, kind: str, writer: bool = True):
    """`check_run_folder`, then hold the folder's lock while the run writes it (only the
    process that writes, `writer`, locks: rank 0 of a distributed run)."""
    check_run_folder(out, resume, overwrite, kind)
    with folder_lock(out) if writer else contextlib.nullcontext():
        yield
