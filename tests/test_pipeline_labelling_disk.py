"""Issue 31 defect 7: `labels` and `index` on a full disk, a read-only folder or under a file-size
limit end in one line naming the file, leave nothing behind, and never a traceback.  Real processes,
a real full disk (a small tmpfs) and a real `ulimit -f`."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from pipeline.cli import main
from tests._disk_helpers import fill, full_disk, limited_file_size, read_only
from tests.test_pipeline_labelling import REPO


@pytest.fixture(scope="module")
def synth(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "root"
    result = CliRunner().invoke(main, ["synth", str(root), "--frames", "3", "--size", "320x96", "--layout", "raw",
                                       "--seed", "0"])
    assert result.exit_code == 0, result.output
    return root


def labels(root: Path, out: Path, *extra: str, preexec=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "pipeline.cli", "labels", str(root), "--out", str(out), "--depth",
                           "gt", "--no-progress", *extra], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"}, preexec_fn=preexec)


def one_line(proc: subprocess.CompletedProcess, *fragments: str) -> str:
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 1 and len(lines) == 1 and lines[0].startswith("Error: "), proc.stderr
    for fragment in fragments:
        assert fragment in lines[0], lines[0]
    return lines[0]


def test_labels_on_a_full_disk_is_one_line_naming_the_lock(synth, tmp_path):
    # Main: a traceback ending in `os.write` of the lock record, OSError [Errno 28].
    with full_disk(tmp_path / "disk") as disk:
        out = disk / "out"
        one_line(labels(synth, out), f"{out / '.lock'}: cannot write the run lock (No space left on device)")
        assert not out.exists()  # the folder it made is gone again


def test_labels_when_the_disk_fills_during_a_shard_is_one_line(synth, tmp_path):
    with full_disk(tmp_path / "disk", size="256k") as disk:
        (disk / ".fill").unlink()  # room for the lock, not for the shard of the 3 frames (~390 KB)
        out = disk / "out"
        one_line(labels(synth, out), f"{out / 'shard-00000.h5'}: cannot write (No space left on device)",
                 "rerun to resume")
        assert not out.exists()


@pytest.mark.slow
def test_labels_under_a_file_size_limit_is_one_line(synth, tmp_path):
    # Main (`ulimit -f 200`, below the shard's ~390 KB): OSError [Errno 27] from write_direct_chunk, then
    # h5py's RuntimeError "Can't decrement id ref count" on close, as a traceback (or a segfault writing
    # the attributes, when the limit falls there).
    out = tmp_path / "out"
    line = one_line(labels(synth, out, preexec=limited_file_size(200 * 1024)),
                    f"{out / 'shard-00000.h5'}: cannot write (File too large)")
    assert "errno" not in line and "HDF5" not in line and "unprocessed" not in line  # no HDF5 internals
    assert not out.exists()
    assert labels(synth, out).returncode == 0  # without the limit the same command works


@pytest.fixture
def split_run(synth, tmp_path) -> Path:
    out = tmp_path / "split"
    for i in (0, 1):
        done = labels(synth, out, "--frames-per-shard", "1", "--num-shards", "2", "--shard-index", str(i))
        assert done.returncode == 0, done.stderr
    return out


@pytest.mark.slow
def test_index_on_a_read_only_folder_is_one_line(split_run):
    # Main: a traceback from mkstemp of failures.csv, OSError [Errno 30] Read-only file system.
    with read_only(split_run):
        result = CliRunner().invoke(main, ["index", str(split_run)])
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output
    assert result.output.strip().splitlines() == [f"Error: {split_run / 'failures.csv'}: cannot write (Read-only "
                                                  "file system)" if os.geteuid() == 0 else
                                                  f"Error: {split_run / 'failures.csv'}: cannot write (Permission "
                                                  "denied)"]
    assert not (split_run / "index.json").exists()
    assert CliRunner().invoke(main, ["index", str(split_run)]).exit_code == 0


@pytest.mark.slow
def test_index_on_a_full_disk_is_one_line(split_run, tmp_path):
    with full_disk(tmp_path / "disk", size="1m") as disk:
        (disk / ".fill").unlink()
        out = disk / "split"
        out.mkdir()
        for part in split_run.iterdir():
            (out / part.name).write_bytes(part.read_bytes())
        fill(disk)
        result = CliRunner().invoke(main, ["index", str(out)])
        assert result.exit_code == 1 and "Traceback" not in result.output, result.output
        assert result.output.strip().splitlines() == [f"Error: {out / 'failures.csv'}: cannot write (No space left "
                                                      "on device)"]
        assert not (out / "index.json").exists() and not list(out.glob(".*.tmp"))
