import os
import subprocess
import sys

import pytest

from mi_face import backend
from mi_face.errors import BackendError


def test_active_backend_has_llvm_16_or_newer():
    state = backend.init()
    assert state.variant in backend.VARIANTS
    if state.variant.startswith("llvm"):
        assert state.llvm.usable and state.llvm.version[0] >= 16


def test_probe_reads_the_version():
    lib = backend.find_llvm()
    probed = backend.probe_llvm(lib.path)
    assert probed.version == lib.version


def test_version_from_file_name():
    assert backend._version_from_name("/usr/lib/libLLVM-15.so.1") == (15,)
    assert backend._version_from_name("libLLVM.so.23.1") == (23, 1)
    assert backend._version_from_name("libfoo.so") is None


def _run(env_extra, code="from mi_face.backend import dr"):
    env = {**os.environ, **env_extra}
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          env=env, timeout=120)


def test_not_a_library_is_refused(tmp_path):
    fake = tmp_path / "libLLVM-17.so"
    fake.write_bytes(b"not an ELF file")
    r = _run({"DRJIT_LIBLLVM_PATH": str(fake)})
    assert r.returncode != 0 and "does not exist or does not load" in r.stderr


OLD = [p for p in ("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1",
                   "/usr/lib/x86_64-linux-gnu/libLLVM-14.so.1",
                   "/usr/lib/aarch64-linux-gnu/libLLVM-15.so.1") if os.path.exists(p)]


@pytest.mark.skipif(not OLD, reason="no LLVM 14/15 library on this machine to test refusal")
def test_old_llvm_is_refused_not_aborted():
    r = subprocess.run([sys.executable, "-m", "mi_face.cli", "doctor"], capture_output=True,
                       text=True, env={**os.environ, "DRJIT_LIBLLVM_PATH": OLD[0]}, timeout=120)
    assert r.returncode == 3, r.stderr  # a clean refusal, not SIGABRT (-6)
    assert "needs LLVM >= 16" in r.stdout and "karellen-llvm-core" in r.stdout


def test_bad_variant_override():
    r = _run({"MI_FACE_VARIANT": "scalar_spectral"})
    assert r.returncode != 0 and "is not one of" in r.stderr


def test_set_variant_validates():
    with pytest.raises(BackendError, match="unknown variant"):
        backend.set_variant("nope")


def test_threads_and_wait_policy():
    assert backend.init().threads >= 1
    assert os.environ.get("OMP_WAIT_POLICY") == "PASSIVE"


@pytest.mark.parametrize("name, value", [("MI_FACE_THREADS", "-1"),
                                         ("MI_FACE_THREADS", "100000"),
                                         ("MI_FACE_TORCH_THREADS", "-1"),
                                         ("MI_FACE_BLAS_THREADS", "many")])
def test_bad_thread_counts_are_one_line_not_a_traceback(name, value):
    r = subprocess.run([sys.executable, "-m", "mi_face.cli", "doctor"], capture_output=True,
                       text=True, env={**os.environ, name: value}, timeout=120)
    assert r.returncode == 3, (r.stdout, r.stderr)
    assert "Traceback" not in r.stderr and f"{name}={value!r}" in r.stdout + r.stderr


def test_settings_are_read_once():
    """Environment variables are read in backend.settings(), once: a later change of the
    environment does not reach a running process."""
    first = backend.settings()
    os.environ["MI_FACE_FREEZE"] = "0" if first.freeze else "1"
    try:
        assert backend.settings() is first
    finally:
        os.environ.pop("MI_FACE_FREEZE")


def test_device_arrays_are_aligned_copies():
    """device_array hands Dr.Jit a 64-byte aligned copy: the values, the shape of a tensor,
    and no aliasing of the numpy source (Dr.Jit maps host memory, and compiles a kernel
    again for another alignment of its inputs)."""
    import numpy as np

    from mi_face.backend import ALIGNMENT, aligned_copy, device_array, mi

    base = np.arange(1001, dtype=np.float32)
    for start in range(4):  # sources at every 4-byte offset
        src = base[start:start + 997]
        a = aligned_copy(src, np.float32)
        assert a.ctypes.data % ALIGNMENT == 0 and np.array_equal(a, src)
        f = device_array(mi.Float, src)
        src_copy = src.copy()
        base[start] = -1.0  # the device array must not follow its source
        assert np.array_equal(np.array(f), src_copy)
        base[start] = start
    t = device_array(mi.TensorXf, np.ones((2, 3, 4)))
    assert t.shape == (2, 3, 4)
    assert np.array_equal(np.array(device_array(mi.UInt32, np.arange(5))), np.arange(5))
    assert np.array(device_array(mi.Bool, [True, False])).tolist() == [True, False]


def test_llvm_probe_cache_is_checked(tmp_path, monkeypatch):
    """A cached probe edited by hand (LLVM 15 claimed for the library in use) is not
    believed: the library is probed again."""
    import json

    monkeypatch.setenv("MI_FACE_CACHE", str(tmp_path))
    lib = backend.find_llvm()
    first = backend._cached_probe(lib.path, "test")
    data = json.loads((tmp_path / "llvm.json").read_text())
    key = next(iter(data["probes"]))
    data["probes"][key] = [15, 0, 0]
    (tmp_path / "llvm.json").write_text(json.dumps(data))
    probes = []
    real = backend.probe_llvm
    monkeypatch.setattr(backend, "probe_llvm", lambda p: probes.append(p) or real(p))
    again = backend._cached_probe(lib.path, "test")
    assert probes and again.version == first.version and again.version[0] >= 16
