"""`mi-face doctor`: what mi_face runs on, and whether it will work."""

from __future__ import annotations

import os
import platform
import sys
from importlib import metadata


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


def report() -> dict:
    """Versions, LLVM, variant, threads, caches and data; never raises."""
    from . import backend
    from .errors import BackendError
    from .resources import cache_dir, shared_data_dir

    out: dict = {
        "python": sys.version.split()[0], "platform": platform.platform(),
        "packages": {d: _version(d) for d in ("mi_face", "mitsuba", "drjit", "torch", "numpy",
                                               "scipy", "trimesh", "OpenEXR", "colour-science",
                                               "h5py", "karellen-llvm-core")},
        "ok": True, "problems": [],
    }
    try:
        state = backend.init()
        from .backend import dr

        out["variant"] = state.variant
        out["llvm"] = ({"path": state.llvm.path, "version": state.llvm.version_str,
                        "origin": state.llvm.origin} if state.llvm else None)
        out["drjit_threads"] = state.threads
        # Run one kernel so that "ok" means the backend really works.
        x = dr.llvm.ad.Float([1.0, 2.0]) if state.variant.startswith("llvm") else None
        if x is not None:
            dr.eval(dr.minimum(x, 1.5))
    except BackendError as e:
        out["ok"] = False
        out["problems"].append(str(e))
        out["variant"] = None
        out["llvm"] = None
    try:
        from .nets.threads import info as torch_info

        out.update(torch_info())
    except ImportError as e:
        out["problems"].append(f"torch is not importable: {e}")
    out["cpu_count"] = os.cpu_count()
    out["kernel_cache"] = backend.kernel_cache_dir()
    out["mi_face_cache"] = str(cache_dir())
    data = shared_data_dir()
    out["shared_data"] = str(data) if data else None
    return out


def format_report(r: dict) -> str:
    llvm = r.get("llvm") or {}
    lines = [
        f"mi_face {r['packages'].get('mi_face') or '?'} on Python {r['python']} "
        f"({r['platform']})",
        f"  mitsuba {r['packages']['mitsuba']}, drjit {r['packages']['drjit']}, "
        f"torch {r.get('torch') or r['packages']['torch']}, numpy {r['packages']['numpy']}",
        f"  LLVM: {llvm.get('version', 'not found')} at {llvm.get('path', '-')} "
        f"({llvm.get('origin', '-')})",
        f"  variant: {r.get('variant') or 'unavailable'}",
        f"  threads: Dr.Jit {r.get('drjit_threads', '-')}, torch {r.get('torch_threads', '-')}"
        f" of {r['cpu_count']} cores (OMP_WAIT_POLICY={r.get('omp_wait_policy', '')})",
        f"  kernel cache: {r['kernel_cache']}",
        f"  mi_face cache: {r['mi_face_cache']}",
        f"  shared data: {r['shared_data'] or 'not found (set MI_FACE_DATA)'}",
    ]
    lines += [f"  PROBLEM: {p}" for p in r["problems"]]
    lines.append("  status: " + ("ok" if r["ok"] else "NOT USABLE"))
    return "\n".join(lines)
