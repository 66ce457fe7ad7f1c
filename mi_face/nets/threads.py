"""Thread settings for torch beside Dr.Jit (docs/conventions.md: they fight otherwise).

torch's OpenMP workers spin-wait between parallel regions by default, starving Dr.Jit's own
thread pool on the same cores (torch ops were measured up to 70x slower at random). The backend
sets ``OMP_WAIT_POLICY=PASSIVE`` (`backend.prepare_torch`, called by `mi_face.nets` before torch
loads its OpenMP runtime), and torch gets an explicit thread count: ``MI_FACE_TORCH_THREADS``
(`backend.settings`), default all cores.
"""

from __future__ import annotations

import os


def configure() -> int:
    """Apply the torch thread count once; returns it."""
    import torch

    from ..backend import settings

    n = settings().torch_threads or os.cpu_count() or 1
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)
    return torch.get_num_threads()


def info() -> dict:
    import torch

    return {"torch": torch.__version__, "torch_threads": configure(),
            "torch_interop_threads": torch.get_num_interop_threads(),
            "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "")}
