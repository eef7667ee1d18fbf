"""`make labels` passes the labelling stage's own confidence threshold: the Makefile's
MIN_CONFIDENCE default and pipeline.labelling.run.KITTI_MIN_CONFIDENCE are one number written twice
(make cannot import it), so this dry run keeps them equal."""

from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import pytest

from pipeline.labelling.run import KITTI_MIN_CONFIDENCE

ROOT = Path(__file__).resolve().parents[1]


def _passed_threshold(depth: str) -> float:
    """The --min-confidence of the `qseg-pipeline labels` line `make -n labels` prints for DEPTH."""
    out = subprocess.run(["make", "-n", "--no-print-directory", "labels", "KITTI_ROOT=/data/kitti_raw",
                          f"DEPTH={depth}", "CHECKPOINT=/data/stereonet.pt"],
                         cwd=ROOT, capture_output=True, text=True, check=True).stdout
    (value,) = re.findall(r"qseg-pipeline labels .*--min-confidence (\S+)", out)
    return float(value)


@pytest.mark.skipif(shutil.which("make") is None, reason="make is not installed")
@pytest.mark.parametrize("depth, expected", [("fused", KITTI_MIN_CONFIDENCE), ("stereonet", KITTI_MIN_CONFIDENCE),
                                             ("sgbm", KITTI_MIN_CONFIDENCE), ("gt", 0.0)])
def test_make_labels_passes_the_stages_threshold(depth, expected):
    assert _passed_threshold(depth) == expected
