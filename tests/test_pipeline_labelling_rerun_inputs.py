"""Issue 31 defects 3 and 4: a resume notices frames whose files changed, and failed frames can come back.

Each shard records a content fingerprint of every frame's input files (`input_files`); a resume
relabels the shards whose frames' fingerprints differ and says so.  `--retry-failed` relabels the
shards holding frames that failed, and a root whose scan now finds a frame it skipped before (a
missing image put back) resumes instead of being refused as a "different manifest".  Real
processes of the CLI, on 320x96 synthetic roots with --depth sgbm and one frame per shard.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.shards.store import ShardReader, read_index
from pipeline.synth import SynthConfig, write_synth

REPO = Path(__file__).resolve().parents[1]
DRIVE = "2011_09_26/2011_09_26_drive_{:04d}_sync"
FRAME0 = "2011_09_26_drive_0001_sync_0000000000"
FRAME1 = "2011_09_26_drive_0002_sync_0000000000"


def frame_files(root: Path, drive: int) -> list[Path]:
    d = root / DRIVE.format(drive)
    return [d / "image_02/data/0000000000.png", d / "image_03/data/0000000000.png",
            d / "proj_depth/groundtruth/image_02/0000000000.png"]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("rerun") / "kitti"
    write_synth(root, SynthConfig(frames=3, layout="raw", width=320, height=96, seed=0), progress=False)
    return root


@pytest.fixture
def root(pristine, tmp_path) -> Path:
    return Path(shutil.copytree(pristine, tmp_path / "kitti"))


def run(*args: object, script: str | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    command = ["-m", "pipeline.cli"] if script is None else ["-c", script]
    return subprocess.run([sys.executable, *command, *map(str, args)], capture_output=True, text=True, cwd=REPO,
                          env=env, timeout=300)


def labels(source: Path, out: Path, *extra: object, script: str | None = None) -> subprocess.CompletedProcess:
    done = run("labels", source, "--out", out, "--depth", "sgbm", "--frames-per-shard", 1, "--no-progress",
               "--score-frames", 0, *extra, script=script)
    assert "Traceback" not in done.stderr, done.stderr
    return done


def failures(out: Path) -> list[dict]:
    with open(out / "failures.csv", newline="") as f:
        return list(csv.DictReader(f))


def images(out: Path) -> dict[str, np.ndarray]:
    found = {}
    for path in sorted(out.glob("shard-*.h5")):
        with ShardReader(path) as reader:
            for i, fid in enumerate(reader.frame_ids):
                found[fid] = reader.read_image(i)
    return found


# --- defect 3: replaced images ---------------------------------------------------------------------

@pytest.mark.slow
def test_a_frame_whose_files_were_replaced_is_relabelled_and_named(root, tmp_path):
    out = tmp_path / "out"
    assert labels(root, out).returncode == 0
    before = images(out)
    assert not np.array_equal(before[FRAME0], before[FRAME1])
    for src, dst in zip(frame_files(root, 2), frame_files(root, 1)):  # frame 1's PNGs over frame 0's
        shutil.copyfile(src, dst)
    done = labels(root, out)
    assert done.returncode == 0, done.stderr
    assert f"relabelling shard-00000.h5: 1 frame's files changed ({FRAME0})" in done.stderr, done.stderr
    assert "1 new shards (2 kept)" in done.stdout, done.stdout
    after = images(out)
    np.testing.assert_array_equal(after[FRAME0], before[FRAME1])  # the new pixels, not the old labels
    np.testing.assert_array_equal(after[FRAME1], before[FRAME1])
    assert run("verify", out).returncode == 0


@pytest.mark.slow
def test_unchanged_files_in_a_copied_root_keep_every_shard(root, tmp_path):
    """The fingerprint is of the files' bytes: a copy with new modification times resumes, and a
    run over it gives byte-identical shards."""
    out = tmp_path / "out"
    assert labels(root, out).returncode == 0
    copy = tmp_path / "copy"
    shutil.copytree(root, copy, copy_function=shutil.copyfile)  # new mtimes
    done = labels(copy, out)
    assert done.returncode == 0 and "0 new shards (3 kept)" in done.stdout, done.stdout + done.stderr
    again = tmp_path / "again"
    assert labels(copy, again).returncode == 0
    for shard in sorted(out.glob("shard-*.h5")):
        assert shard.read_bytes() == (again / shard.name).read_bytes()
    with ShardReader(out / "shard-00000.h5") as reader:
        recorded = reader.attrs["input_files"]
    assert [fid for fid, _fp in recorded] == [FRAME0] and len(recorded[0][1]) == 32


# --- defect 4: failed frames come back --------------------------------------------------------------

@pytest.mark.slow
def test_a_missing_image_put_back_comes_back_with_retry_failed(root, tmp_path):
    manifest = tmp_path / "m.csv"
    assert run("manifest", root, "-o", manifest).returncode == 0
    right = frame_files(root, 2)[1]
    moved = tmp_path / "moved.png"
    shutil.move(right, moved)
    out = tmp_path / "out"
    first = labels(manifest, out)
    assert first.returncode == 1 and [r["frame_id"] for r in failures(out)] == [FRAME1]
    shutil.move(moved, right)
    done = labels(manifest, out, "--retry-failed")
    assert done.returncode == 0, done.stderr
    assert f"1 of 1 failed frames came back: {FRAME1}" in done.stderr, done.stderr
    assert "1 new shards (2 kept)" in done.stdout
    assert failures(out) == [] and read_index(out)["num_failures"] == 0
    assert FRAME1 in images(out)


FLAKY = """
import os, sys
import pipeline.depth.backends as backends
from stereonet.errors import BackendError
make = backends.make_backend
def flaky(*args, **kwargs):
    backend = make(*args, **kwargs)
    class Flaky:
        name = backend.name
        def config(self):
            return backend.config()
        def __call__(self, frame):
            if os.environ.get("QSEG_TEST_FAIL") == frame.frame_id:
                raise BackendError(f"{frame.frame_id}: transient failure (test)")
            return backend(frame)
    return Flaky()
backends.make_backend = flaky
from pipeline.cli import main
sys.argv = ["qseg-pipeline", *sys.argv[1:]]
main()
"""


@pytest.mark.slow
def test_retry_failed_relabels_a_failure_whose_files_did_not_change(root, tmp_path, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setenv("QSEG_TEST_FAIL", FRAME0)
    assert labels(root, out, script=FLAKY).returncode == 1
    monkeypatch.delenv("QSEG_TEST_FAIL")
    plain = labels(root, out, script=FLAKY)
    assert plain.returncode == 1 and "0 new shards (3 kept)" in plain.stdout
    assert "1 frame failed in an earlier run and was not retried (--retry-failed retries it)" in plain.stderr, \
        plain.stderr
    done = labels(root, out, "--retry-failed", script=FLAKY)
    assert done.returncode == 0, done.stderr
    assert f"1 of 1 failed frames came back: {FRAME0}" in done.stderr and "1 new shards (2 kept)" in done.stdout


@pytest.mark.slow
@pytest.mark.parametrize("source", ["root", "rebuilt manifest"])
def test_a_frame_the_scan_skipped_comes_back_instead_of_a_different_manifest(root, tmp_path, source):
    right = frame_files(root, 2)[1]
    moved = tmp_path / "moved.png"
    shutil.move(right, moved)
    out = tmp_path / "out"
    first = labels(root, out)
    assert first.returncode == 1 and "skipped by the scan" in failures(out)[0]["reason"]
    shutil.move(moved, right)
    if source == "root":
        src = root
    else:
        src = tmp_path / "m.csv"
        assert run("manifest", root, "-o", src).returncode == 0
    done = labels(src, out)
    assert done.returncode == 0, done.stderr
    assert "different manifest" not in done.stderr
    assert f"1 of 1 failed frames came back: {FRAME1}" in done.stderr, done.stderr
    assert failures(out) == []
    index = read_index(out)
    assert index["num_frames"] == 3 and len(index["shards"]) == 3
    assert run("verify", out).returncode == 0
    # the frame shifted every later group: each shard holds what a fresh run gives
    fresh = tmp_path / "fresh"
    assert labels(src, fresh).returncode == 0
    assert json.dumps(sorted(images(out))) == json.dumps(sorted(images(fresh)))
    for shard in sorted(fresh.glob("shard-*.h5")):
        with ShardReader(shard) as a, ShardReader(out / shard.name) as b:
            assert a.frame_ids == b.frame_ids
            np.testing.assert_array_equal(a.read_label(0), b.read_label(0))


@pytest.mark.slow
def test_another_root_into_the_same_out_is_still_refused(root, tmp_path):
    out = tmp_path / "out"
    assert labels(root, out).returncode == 0
    other = tmp_path / "other"
    write_synth(other, SynthConfig(frames=2, layout="raw", width=320, height=96, seed=5), progress=False)
    done = labels(other, out)
    assert done.returncode != 0 and "different manifest" in done.stderr
