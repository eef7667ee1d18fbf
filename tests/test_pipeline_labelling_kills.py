"""Issue 21 item 5: `labels --workers 2` whose main process gets `kill -9` or `kill -TERM` (what
Slurm sends first) leaves no process, no temp file and no blocking lock, and the rerun resumes to
shards byte-identical to an uninterrupted run.  Real processes, the real `labels` command."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pipeline.base.run_lock import RunLocked, hold_run_lock
from tests.test_pipeline_labelling import REPO, file_hashes
from tests.test_pipeline_labelling_faults import children, leftovers, wait_for

# The `labels` command over FakeManifest scenes (analytic, 320x96); a per-frame delay keeps the
# run going long enough to be killed in the middle.  Frames, delay and --out come from argv.
CLI_SCRIPT = """
import sys
import pipeline.inputs.manifest
from tests._labels_helpers import FakeManifest
pipeline.inputs.manifest.manifest_or_root = lambda source, progress=False: FakeManifest(int(sys.argv[3]), delay=float(sys.argv[4]))
from pipeline.cli import main
main(["labels", sys.argv[1], "--out", sys.argv[2], "--depth", "gt", "--workers", "2", "--no-progress",
      "--frames-per-shard", "3"])
"""
FRAMES = 12


def labels_process(tmp_path: Path, out: Path, delay: float) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", CLI_SCRIPT, str(tmp_path), str(out), str(FRAMES), str(delay)],
                            cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})


def alive(pid: int) -> bool:
    """The process exists and is not a zombie (a zombie holds no memory, file or lock)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rpartition(")")[2].split()[0] != "Z"


def finish(tmp_path: Path, out: Path) -> subprocess.CompletedProcess:
    proc = labels_process(tmp_path, out, 0.0)
    stdout, stderr = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> dict[str, str]:
    tmp = tmp_path_factory.mktemp("reference")
    done = finish(tmp, tmp / "out")
    assert done.returncode == 0, done.stderr
    return file_hashes(tmp / "out")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_killed_main_process_leaves_nothing_and_the_rerun_resumes_exactly(tmp_path, reference, sig):
    out = tmp_path / "out"
    proc = labels_process(tmp_path, out, 0.25)
    workers: list[int] = []
    try:
        wait_for(lambda: (out / "shard-00000.h5").exists() and any(out.glob(".shard-*.tmp")), proc)
        workers = children(proc.pid)
        assert len(workers) == 2, workers
        proc.send_signal(sig)
        proc.wait(timeout=30)
        deadline = time.monotonic() + 5
        while any(map(alive, workers)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [pid for pid in workers if alive(pid)] == []  # main: both orphaned for good
        _, err = proc.communicate(timeout=30)  # the workers gone, nothing holds the pipes
    finally:
        proc.kill()
        for pid in workers:
            if alive(pid):
                os.kill(pid, signal.SIGKILL)
    if sig == signal.SIGTERM:
        assert proc.returncode == 128 + signal.SIGTERM, err  # main: -15, no message
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "terminated (SIGTERM)" in lines[0] and "rerun to resume" in lines[0], err
        assert leftovers(out) == []  # main: .lock and a .shard-*.tmp
    assert not (out / "index.json").exists()
    done = finish(tmp_path, out)  # main: refused, "another labelling run is writing here (pid N)"
    assert done.returncode == 0, done.stderr
    assert "kept" in done.stdout and "(0 kept)" not in done.stdout, done.stdout
    assert leftovers(out) == []
    assert file_hashes(out) == reference


def test_a_lock_held_by_the_orphans_of_a_dead_pid_is_named_as_such(tmp_path, monkeypatch):
    # A dead holder whose child still holds the lock (a child that did not die with it): refused, said so.
    code = ("import os, sys, time\nfrom pipeline.base.run_lock import hold_run_lock\n"
            "with hold_run_lock(sys.argv[1]):\n"
            "    child = os.fork()\n"
            "    if child == 0:\n        time.sleep(30)\n        os._exit(0)\n"
            "    print(child, flush=True)\n    os._exit(0)\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, stdout=subprocess.PIPE, text=True)
    child = int(proc.stdout.readline())
    try:
        proc.wait(timeout=10)
        monkeypatch.setattr("pipeline.base.run_lock.DEAD_HOLDER_WAIT_S", 0.2)
        with pytest.raises(RunLocked, match=f"pid {proc.pid} .*that process is gone, but processes it started"):
            with hold_run_lock(tmp_path):
                pass
    finally:
        os.kill(child, signal.SIGKILL)
    deadline = time.monotonic() + 5
    while alive(child) and time.monotonic() < deadline:
        time.sleep(0.05)
    with hold_run_lock(tmp_path):  # the child gone, the lock of a dead pid blocks nothing
        pass
