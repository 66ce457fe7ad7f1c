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


def test_a_damaged_shard_is_rendered_again_with_a_line(tmp_path):
    out = tmp_path / "c"
    generate(out, 4, "builtin", size=32, spp=1, shard_size=2, progress=lambda m: None)
    shard = out / "shard_00001.npz"
    good = shard.read_bytes()
    shard.write_bytes(good[: len(good) // 3])  # a truncated write
    messages = []
    generate(out, 4, "builtin", size=32, spp=1, shard_size=2, progress=messages.append)
    assert any("shard_00001.npz is damaged" in m for m in messages), messages
    assert len(Corpus(out)) == 4 and Corpus(out).get([3])["images"].shape[0] == 1


def test_a_second_corpus_job_into_one_folder_fails_at_once(tmp_path):
    from mi_face.errors import OutputError
    from mi_face.fileio import folder_lock

    out = tmp_path / "c"
    with folder_lock(out), pytest.raises(OutputError, match="being written by another"):
        generate(out, 2, "builtin", size=32, spp=1, shard_size=2, progress=lambda m: None)
