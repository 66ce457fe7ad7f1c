"""A corpus job stopped by SIGTERM (a batch system's kill) takes its worker processes along."""

import os
import signal
import subprocess
import sys
import time

import pytest

from mi_face.data.corpus import Corpus, generate


@pytest.mark.skipif(sys.platform == "win32", reason="POSIX signals and process groups")
def test_sigterm_stops_the_workers_and_the_corpus_resumes(tmp_path):
    out = tmp_path / "c"
    cmd = [sys.executable, "-m", "mi_face.cli", "corpus", "-o", str(out), "--images", "40",
           "--model", "builtin", "--size", "48", "--spp", "2", "--shard-size", "2",
           "--workers", "2"]
    # Its own process group: the workers share it, so the group empties only when they exit.
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not any(out.glob("shard_*.npz")) and time.time() < deadline:
        assert proc.poll() is None, proc.stderr.read()
        time.sleep(0.2)
    proc.send_signal(signal.SIGTERM)  # the parent alone, as a batch system does
    assert proc.wait(60) == 130 and "interrupted" in proc.stderr.read()
    for _ in range(100):  # the terminated workers may take a moment to exit
        try:
            os.killpg(proc.pid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.1)
    else:
        pytest.fail("worker processes survived their parent")
    done = len(list(out.glob("shard_*.npz")))
    assert 0 < done < 20
    generate(out, 40, "builtin", size=48, spp=2, shard_size=2, progress=lambda m: None)
    assert len(Corpus(out)) == 40
