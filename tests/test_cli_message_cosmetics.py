"""Issue 31 cosmetic items: no class path in an error a DataLoader worker raised, no bare `libpng
error:` line on stderr (libpng's words go into the one line naming the file)."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from torch.utils.data import DataLoader, Dataset

from pipeline.cli import main
from pipeline.commands.cli_errors import one_line
from pipeline.depth.training_data import BadFrames
from tests.test_pipeline_labelling import REPO
from tests.test_train_predict_limits import checkpoint  # noqa: F401  (fixture)


class _Raises(Dataset):
    def __init__(self, exc: Exception) -> None:
        self.exc = exc

    def __len__(self) -> int:
        return 1

    def __getitem__(self, i):
        raise self.exc


def _from_worker(exc: Exception) -> Exception:
    loader = iter(DataLoader(_Raises(exc), batch_size=None, num_workers=1))
    try:
        next(loader)
    except Exception as raised:  # noqa: BLE001  (what torch re-raises)
        return raised
    finally:
        del loader
    raise AssertionError("the worker raised nothing")


def test_a_worker_error_without_error_in_its_class_name_has_no_class_path():
    # Main: "pipeline.depth.training_data.BadFrames: 32 draws ..." (only ...Error/...Exception were cut).
    raised = _from_worker(BadFrames("32 draws in a row hit unreadable frames; last: a.png: truncated"))
    assert one_line(raised) == "32 draws in a row hit unreadable frames; last: a.png: truncated"
    raised = _from_worker(BadFrames("first line\nsecond: line"))  # a message of two lines: one line
    assert one_line(raised) == "first line second: line"


def _damaged_png(path: Path, size=(64, 96)) -> Path:
    """A PNG whose header and end are intact and whose first IDAT chunk fails its CRC."""
    ok, buf = cv2.imencode(".png", np.random.default_rng(0).integers(0, 255, (*size, 3), dtype=np.uint8))
    data = bytearray(buf.tobytes())
    at = data.find(b"IDAT") + 4
    data[at + 10] ^= 0xFF
    path.write_bytes(bytes(data))
    return path


@pytest.mark.slow
def test_predict_quotes_libpng_in_its_line_and_prints_no_bare_libpng_line(checkpoint, tmp_path):  # noqa: F811
    images = tmp_path / "images"
    images.mkdir()
    bad = _damaged_png(images / "a.png")
    cv2.imwrite(str(images / "b.png"), np.zeros((64, 96, 3), np.uint8))
    out = tmp_path / "pred"
    done = subprocess.run([sys.executable, "-m", "train.cli", "predict", str(checkpoint), str(images), "--out", str(out)],
                          cwd=REPO, capture_output=True, text=True, timeout=300, env={**os.environ, "OMP_NUM_THREADS": "1"})
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and not [line for line in lines if line.startswith("libpng")], lines
    assert lines[0] == f"skipped {bad}: not a readable image (libpng: IDAT: CRC error)", lines


@pytest.mark.slow
def test_labels_quotes_libpng_in_failures_csv_and_prints_no_bare_libpng_line(tmp_path):
    root = tmp_path / "root"
    assert CliRunner().invoke(main, ["synth", str(root), "--frames", "3", "--size", "320x96", "--layout", "raw",
                                     "--seed", "0"]).exit_code == 0
    bad = sorted(root.glob("*/*/image_02/data/*.png"))[0]
    size = cv2.imread(str(bad)).shape[:2]
    _damaged_png(bad, size)
    out = tmp_path / "out"
    done = subprocess.run([sys.executable, "-m", "pipeline.cli", "labels", str(root), "--out", str(out), "--depth", "gt",
                           "--no-progress"], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert done.returncode == 1, done.stderr
    assert not [line for line in done.stderr.splitlines() if line.startswith("libpng")], done.stderr
    with open(out / "failures.csv") as f:
        reasons = [row["reason"] for row in csv.DictReader(f)]
    assert len(reasons) == 1 and reasons[0].endswith(f"{bad}: cannot decode PNG (libpng: IDAT: CRC error)"), reasons
