"""Issue 31 defect 1: a JPEG whose compressed data is damaged (markers intact) fails its frame.

libjpeg only warns ("Corrupt JPEG data: ...") and cv2 returns the half-garbage image, so the
reader surfaces the warning itself (`pipeline.base.jpeg_decode`).  The CLI runs are real processes:
the warning is written to file descriptor 2, which click's CliRunner does not see.
"""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from labels.errors import FrameError
from pipeline.base.jpeg_decode import decode_jpeg
from pipeline.base.pngio import read_rgb
from pipeline.synth import SynthConfig, write_synth

REPO = Path(__file__).resolve().parents[1]
DAMAGED = "2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000.jpg"


def to_jpeg(root: Path) -> None:
    for png in sorted(root.rglob("*.png")):
        if "proj_depth" not in png.parts:
            assert cv2.imwrite(str(png.with_suffix(".jpg")), cv2.imread(str(png)), [cv2.IMWRITE_JPEG_QUALITY, 92])
            png.unlink()


def zero_scan_bytes(path: Path, count: int = 64) -> None:
    """Zero `count` bytes in the middle of the JPEG's entropy-coded data (SOS header and EOI intact)."""
    data = bytearray(path.read_bytes())
    sos = data.find(b"\xff\xda")
    start = sos + 2 + int.from_bytes(data[sos + 2:sos + 4], "big")
    middle = (start + len(data) - 2) // 2
    data[middle:middle + count] = bytes(count)
    path.write_bytes(bytes(data))


@pytest.fixture(scope="module")
def damaged_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("jpegdamage") / "kitti"
    write_synth(root, SynthConfig(frames=3, layout="raw", width=320, height=96, seed=0), progress=False)
    to_jpeg(root)
    zero_scan_bytes(root / DAMAGED)
    return root


def cli(*args: object) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=REPO, env=env, timeout=300)


@pytest.mark.slow
def test_labels_fails_the_damaged_frame_naming_the_file(damaged_root, tmp_path):
    out = tmp_path / "out"
    done = cli("labels", damaged_root, "--out", out, "--depth", "sgbm", "--no-progress")
    assert done.returncode == 1, done.stdout + done.stderr
    assert "Traceback" not in done.stderr
    with open(out / "failures.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 1, rows
    assert rows[0]["frame_id"] == "2011_09_26_drive_0001_sync_0000000000"
    assert str(damaged_root / DAMAGED) in rows[0]["reason"] and "Corrupt JPEG data" in rows[0]["reason"]
    assert "\n" not in rows[0]["reason"]
    # libjpeg's bare line, which names no file, is not printed: the failure says it with the file
    assert not any(line.startswith("Corrupt JPEG") for line in done.stderr.splitlines()), done.stderr


def test_manifest_decode_skips_the_damaged_frame(damaged_root, tmp_path):
    done = cli("manifest", damaged_root, "-o", tmp_path / "m.csv", "--decode", "--json")
    assert done.returncode == 0, done.stderr
    assert "2 frames" in done.stdout or '"frames": 2' in done.stdout, done.stdout
    assert str(damaged_root / DAMAGED) in done.stdout and "Corrupt JPEG data" in done.stdout
    strict = cli("manifest", damaged_root, "-o", tmp_path / "s.csv", "--decode", "--strict")
    assert strict.returncode != 0 and "Traceback" not in strict.stderr


def test_a_whole_jpeg_decodes_as_cv2_does_and_the_damaged_one_raises(damaged_root):
    whole = damaged_root / DAMAGED.replace("image_02", "image_03")
    np.testing.assert_array_equal(read_rgb(whole), cv2.imread(str(whole))[:, :, ::-1])
    with pytest.raises(FrameError, match="damaged JPEG data"):
        read_rgb(damaged_root / DAMAGED)


def test_stderr_is_restored_and_threads_each_get_their_own_verdict(damaged_root):
    """Decodes from several threads at once: each damaged one raises, each whole one does not, and
    fd 2 is the same file afterwards."""
    whole = (damaged_root / DAMAGED.replace("image_02", "image_03")).read_bytes()
    bad = (damaged_root / DAMAGED).read_bytes()
    before = os.fstat(2)
    verdicts: dict[int, bool] = {}

    def job(i: int) -> None:
        try:
            decode_jpeg(bad if i % 2 else whole, cv2.IMREAD_COLOR, f"frame{i}.jpg")
            verdicts[i] = True
        except FrameError as err:
            assert f"frame{i}.jpg" in str(err)
            verdicts[i] = False

    threads = [threading.Thread(target=job, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert verdicts == {i: i % 2 == 0 for i in range(8)}
    after = os.fstat(2)
    assert (before.st_dev, before.st_ino) == (after.st_dev, after.st_ino)
