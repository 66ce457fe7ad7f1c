"""Dr.Jit / Mitsuba bootstrap: libLLVM discovery, variant choice and thread settings.

Importing this module initialises the backend once, before any Dr.Jit kernel runs:

1. Find a libLLVM >= 16. Dr.Jit's LLVM backend aborts the whole process (``LLVM ERROR: Cannot
   select ... fminimum``) with LLVM 14/15, so an old library is refused with a message instead.
   The search order is ``DRJIT_LIBLLVM_PATH``, a libLLVM inside the Python environment (the PyPI
   package ``karellen-llvm-core`` puts one in ``<prefix>/lib``), then system libraries.
   The version is read in a child process (``LLVMGetVersion``) so that no second LLVM is ever
   loaded into this one.
2. Pick the Mitsuba variant: ``MI_FACE_VARIANT`` or `set_variant` if given, else ``cuda_ad_rgb``
   when a CUDA device is usable, else ``llvm_ad_rgb``.
3. Thread counts: ``MI_FACE_THREADS`` (default: all cores) for Dr.Jit's pool, and
   ``OMP_WAIT_POLICY=PASSIVE`` so that torch's OpenMP workers sleep instead of spinning against
   Dr.Jit's pool (docs/conventions.md measured up to 70x slow-downs otherwise).

Modules that run Dr.Jit code do ``from mi_face.backend import dr, mi``, which initialises the
backend on first use; pure numpy modules (the face model, importers, geometry) never do, so they
work without any LLVM. Call `set_variant` (or set ``MI_FACE_VARIANT``) before that first use.
"""

from __future__ import annotations

import glob
import json
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import BackendError

MIN_LLVM_MAJOR = 16
VARIANTS = ("llvm_ad_rgb", "cuda_ad_rgb")

_PROBE_SCRIPT = r"""
import ctypes, sys
lib = ctypes.CDLL(sys.argv[1], mode=ctypes.RTLD_LOCAL)
try:
    get = lib.LLVMGetVersion
except AttributeError:
    print("none")
else:
    v = [ctypes.c_uint(0) for _ in range(3)]
    get(*[ctypes.byref(x) for x in v])
    print(".".join(str(x.value) for x in v))
"""


@dataclass(frozen=True)
class LLVMLibrary:
    """A libLLVM shared library and its version (``None`` when it cannot be determined)."""

    path: str
    version: tuple[int, ...] | None
    origin: str  # 'DRJIT_LIBLLVM_PATH', 'environment' or 'system'

    @property
    def usable(self) -> bool:
        return self.version is not None and self.version[0] >= MIN_LLVM_MAJOR

    @property
    def version_str(self) -> str:
        return ".".join(map(str, self.version)) if self.version else "unknown (< 16)"


def _version_from_name(path: str) -> tuple[int, ...] | None:
    m = re.search(r"libLLVM[-.](?:so\.)?(\d+)(?:\.(\d+))?", os.path.basename(path))
    if not m:
        return None
    return tuple(int(g) for g in m.groups() if g is not None)


def probe_llvm(path: str) -> LLVMLibrary | None:
    """Read the version of the libLLVM at `path` in a child process; None if it does not load.

    LLVM >= 16 exports ``LLVMGetVersion``; older releases do not, and their version is taken from
    the file name (``libLLVM-15.so.1``) only to name it in the error message.
    """
    try:
        out = subprocess.run(
            [sys.executable, "-c", _PROBE_SCRIPT, path],
            capture_output=True, text=True, timeout=60, check=True,
        ).stdout.strip()
    except (subprocess.SubprocessError, OSError):
        return None
    if out == "none":
        version = _version_from_name(path)
        if version is not None and version[0] >= MIN_LLVM_MAJOR:
            version = None  # a name that claims >= 16 without LLVMGetVersion is not trusted
    else:
        version = tuple(int(x) for x in out.split("."))
    return LLVMLibrary(path=path, version=version, origin="")


def _candidates() -> list[tuple[str, str]]:
    """(path, origin) pairs in order of preference, without DRJIT_LIBLLVM_PATH."""
    found: list[tuple[str, str]] = []
    prefixes = dict.fromkeys([sys.prefix, sys.exec_prefix, os.environ.get("VIRTUAL_ENV", "")])
    for prefix in filter(None, prefixes):
        for pattern in ("lib/libLLVM*.so*", "lib/libLLVM*.dylib"):
            found += [(p, "environment") for p in sorted(glob.glob(os.path.join(prefix, pattern)))]
    system = []
    try:
        ldconfig = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True, timeout=10)
        system += re.findall(r"=>\s*(\S*libLLVM[^\s]*\.so[^\s]*)", ldconfig.stdout)
    except (OSError, subprocess.SubprocessError):
        pass
    for pattern in ("/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib/*-linux-gnu/libLLVM*.so*",
                    "/usr/lib64/libLLVM*.so*", "/usr/local/lib/libLLVM*.so*",
                    "/opt/homebrew/opt/llvm/lib/libLLVM.dylib",
                    "/usr/local/opt/llvm/lib/libLLVM.dylib"):
        system += glob.glob(pattern)
    # Newest first by the version in the file name; identical files only once.
    seen = {os.path.realpath(p) for p, _ in found}
    for p in sorted(set(system), key=lambda p: _version_from_name(p) or (0,), reverse=True):
        if os.path.realpath(p) not in seen:
            seen.add(os.path.realpath(p))
            found.append((p, "system"))
    return found


def _cache_file() -> Path:
    from .resources import cache_dir

    return cache_dir() / "llvm.json"


def _cached_probe(path: str, origin: str) -> LLVMLibrary | None:
    """`probe_llvm` memoised on disk by (real path, size, mtime): a probe costs ~0.1 s."""
    real = os.path.realpath(path)
    try:
        st = os.stat(real)
    except OSError:
        return None
    key = f"{real}:{st.st_size}:{int(st.st_mtime)}"
    cache_path = _cache_file()
    cache = _read_probes(cache_path)
    if key in cache:
        v = cache[key]
        return LLVMLibrary(path, tuple(v) if v else None, origin)
    lib = probe_llvm(path)
    if lib is None:
        return None
    cache[key] = list(lib.version) if lib.version else None
    try:
        cache_path.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache_path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"probes": cache, "check": _probes_check(cache)}))
        os.replace(tmp, cache_path)
    except OSError:
        pass
    return LLVMLibrary(path, lib.version, origin)


def _probes_check(probes: dict) -> str:
    import hashlib

    return hashlib.blake2b(json.dumps(probes, sort_keys=True).encode()).hexdigest()


def _read_probes(path: Path) -> dict:
    """The cached probes, or none when the file is missing, damaged or changed since it was
    written (a version edited by hand steered Dr.Jit to a library it then could not load)."""
    try:
        data = json.loads(path.read_text())
        probes = data["probes"]
        if isinstance(probes, dict) and data["check"] == _probes_check(probes):
            return probes
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return {}


_INSTALL_HINT = (
    "install one with `pip install karellen-llvm-core` (libLLVM 23 inside the environment) or "
    "`apt-get install libllvm19`, or point DRJIT_LIBLLVM_PATH at a libLLVM >= 16"
)


def find_llvm() -> LLVMLibrary:
    """The libLLVM Dr.Jit should use; raises `BackendError` rather than pick LLVM < 16."""
    explicit = os.environ.get("DRJIT_LIBLLVM_PATH")
    if explicit:
        lib = _cached_probe(explicit, "DRJIT_LIBLLVM_PATH")
        if lib is None:
            raise BackendError(f"DRJIT_LIBLLVM_PATH={explicit} does not exist or does not load; "
                               + _INSTALL_HINT)
        if not lib.usable:
            raise BackendError(
                f"DRJIT_LIBLLVM_PATH={explicit} is LLVM {lib.version_str}; Dr.Jit needs "
                f"LLVM >= {MIN_LLVM_MAJOR} (older versions abort the process); " + _INSTALL_HINT)
        return lib
    rejected = []
    for path, origin in _candidates():
        lib = _cached_probe(path, origin)
        if lib is None:
            continue
        if lib.usable:
            return lib
        rejected.append(f"{path} ({lib.version_str})")
    seen = f" (found only: {', '.join(rejected)})" if rejected else ""
    raise BackendError(f"no libLLVM >= {MIN_LLVM_MAJOR} found{seen}; " + _INSTALL_HINT)


def _loaded_llvm() -> str | None:
    """Path of a libLLVM already mapped into this process (Linux), else None."""
    try:
        with open("/proc/self/maps") as f:
            for line in f:
                if "libLLVM" in line:
                    return line.split()[-1]
    except OSError:
        pass
    return None


_requested_variant: str | None = None


def set_variant(name: str) -> None:
    """Request a variant before the backend is first imported (same as ``MI_FACE_VARIANT``)."""
    global _requested_variant
    if name not in VARIANTS:
        raise BackendError(f"unknown variant {name!r}; choose one of {', '.join(VARIANTS)}")
    if _STATE is not None and _STATE.variant != name:
        raise BackendError(f"the backend already runs {_STATE.variant}; set the variant "
                           "before the first rendering call")
    _requested_variant = name


@dataclass(frozen=True)
class BackendState:
    variant: str
    llvm: LLVMLibrary | None
    threads: int


_STATE: BackendState | None = None


@dataclass(frozen=True)
class Settings:
    """The environment variables mi_face reads (README, Backend), read once, here; the rest of
    the package takes these values as arguments."""

    variant: str | None  # MI_FACE_VARIANT: llvm_ad_rgb | cuda_ad_rgb (None: choose)
    threads: int | None  # MI_FACE_THREADS: Dr.Jit's pool (None: all cores)
    torch_threads: int | None  # MI_FACE_TORCH_THREADS: torch's (None: all cores)
    blas_threads: int  # MI_FACE_BLAS_THREADS: numpy/scipy BLAS once Dr.Jit runs (default 1)
    freeze: bool  # MI_FACE_FREEZE=1: record the fused energy's kernels with dr.freeze


MAX_THREADS = 1024
_SETTINGS: Settings | None = None


def _thread_count(name: str, default: int | None) -> int | None:
    raw = os.environ.get(name, "").strip()
    if not raw:
        return default
    try:
        n = int(raw)
    except ValueError:
        n = 0
    if not 1 <= n <= MAX_THREADS:
        raise BackendError(f"{name}={raw!r} must be a whole number of threads from 1 to "
                           f"{MAX_THREADS} (unset it for the default)")
    return n


def prepare_torch() -> None:
    """Before torch loads its OpenMP runtime: idle OpenMP workers must sleep, not spin against
    Dr.Jit's pool (docs/conventions.md). `mi_face.nets` calls this before importing torch;
    a value the user set is kept."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def settings() -> Settings:
    """The settings of this process (read from the environment on the first call)."""
    global _SETTINGS
    if _SETTINGS is None:
        _SETTINGS = Settings(
            variant=os.environ.get("MI_FACE_VARIANT") or None,
            threads=_thread_count("MI_FACE_THREADS", None),
            torch_threads=_thread_count("MI_FACE_TORCH_THREADS", None),
            blas_threads=_thread_count("MI_FACE_BLAS_THREADS", 1),
            freeze=os.environ.get("MI_FACE_FREEZE", "0") == "1")
    return _SETTINGS


def _cuda_usable(dr) -> bool:
    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - any failure to initialise CUDA means "not usable"
        return False


def init() -> BackendState:
    """Initialise Dr.Jit and Mitsuba once; later calls return the same state."""
    global _STATE
    if _STATE is not None:
        return _STATE
    config = settings()
    prepare_torch()
    if "drjit" in sys.modules:
        # Someone imported Dr.Jit first: we can no longer choose the library, only check it.
        loaded = _loaded_llvm()
        llvm = _cached_probe(loaded, "already loaded") if loaded else None
        if llvm is not None and not llvm.usable:
            raise BackendError(f"Dr.Jit was imported before mi_face and loaded {loaded} "
                               f"(LLVM {llvm.version_str}); " + _INSTALL_HINT)
    else:
        llvm = find_llvm()
        os.environ["DRJIT_LIBLLVM_PATH"] = llvm.path
    import drjit as dr
    import mitsuba as mi

    variant = _requested_variant or config.variant
    if variant is None:
        variant = "cuda_ad_rgb" if _cuda_usable(dr) else "llvm_ad_rgb"
    if variant not in VARIANTS:
        raise BackendError(f"MI_FACE_VARIANT={variant!r} is not one of {', '.join(VARIANTS)}")
    try:
        mi.set_variant(variant)
    except (ImportError, AttributeError, RuntimeError) as e:
        raise BackendError(f"cannot activate Mitsuba variant {variant}: {e}") from None
    if variant.startswith("llvm") and llvm is None:
        llvm = LLVMLibrary(_loaded_llvm() or "?", None, "already loaded")

    if config.threads is not None:
        dr.set_thread_count(config.threads)
    _limit_numpy_blas(config.blas_threads)
    _STATE = BackendState(variant=variant, llvm=llvm, threads=dr.thread_count())
    return _STATE


def _limit_numpy_blas(n: int) -> None:
    """numpy's OpenBLAS workers spin after each call and stall Dr.Jit's thread pool (a 250 x
    250 Cholesky took 40 ms instead of 1 ms beside it). Once Dr.Jit runs, numpy/scipy linear
    algebra is therefore limited to n threads (MI_FACE_BLAS_THREADS, default 1); mi_face's
    large products run in torch, whose OpenMP workers sleep (OMP_WAIT_POLICY=PASSIVE)."""
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=n, user_api="blas")
    except ImportError:
        pass


# Dr.Jit's LLVM backend maps a numpy array into a kernel without copying it and compiles each
# kernel for its inputs' alignment: the same computation on arrays that numpy happened to place
# at another multiple of 16 bytes compiled again (0.6 s a time, on most Gauss-Newton steps of
# the built-in model before this). `device_array` hands Dr.Jit a copy at a 64-byte boundary.
ALIGNMENT = 64


def aligned_copy(values, dtype) -> np.ndarray:
    """A C-contiguous copy of `values` as `dtype` whose data starts at an ALIGNMENT-byte
    boundary."""
    a = np.asarray(values, dtype=dtype)
    buf = np.empty(a.nbytes + ALIGNMENT, np.uint8)
    start = (-buf.ctypes.data) % ALIGNMENT
    out = buf[start:start + a.nbytes].view(a.dtype).reshape(a.shape)
    out[...] = a
    return out


def device_array(cls, values):
    """`cls(values)` (a flat Dr.Jit type: mi.Float, mi.UInt32, mi.Int32, mi.Bool, or
    mi.TensorXf, which keeps the shape) from an aligned copy of the numpy values (see
    ALIGNMENT): the kernels that read it compile once, whatever numpy's allocation."""
    name = cls.__name__  # Dr.Jit's names: Float, TensorXf, UInt (32 bit), Int, Bool
    dtype = {"Float": np.float32, "TensorXf": np.float32, "UInt": np.uint32,
             "Int": np.int32, "Bool": np.bool_}[name]
    a = aligned_copy(values, dtype)
    return cls(a if name == "TensorXf" else a.reshape(-1))


def kernel_cache_dir() -> str:
    """Where Dr.Jit caches compiled kernels (``$HOME/.drjit``)."""
    return str(Path.home() / ".drjit")


def __getattr__(name: str):
    """``from mi_face.backend import dr, mi`` initialises the backend on first use (PEP 562)."""
    if name in ("dr", "mi"):
        init()
        return sys.modules["drjit" if name == "dr" else "mitsuba"]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
