"""benchmarks/frame_rename.py: a real GT frame copied into the other benchmark layout under another id
loads with the same pixels, GT and calibration, and only its name and layout differ."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from frame_rename import RENAMED_ID, renamed_frame  # noqa: E402
from real_frames import kitti_root, load_real_frame  # noqa: E402


@pytest.mark.parametrize("name, layout", [("KITTI 2015 000005", "stereo2012"), ("KITTI 2012 000070", "stereo2015")])
def test_the_renamed_frame_is_the_same_frame_under_another_name(tmp_path, name, layout):
    if not kitti_root(name).is_dir():
        pytest.skip(f"{kitti_root(name)} not found")
    frame, other = load_real_frame(name), renamed_frame(name, tmp_path / "root")
    assert other.frame_id == f"{layout}_training_{RENAMED_ID}" != frame.frame_id
    assert np.array_equal(other.left, frame.left) and np.array_equal(other.right, frame.right)
    assert np.array_equal(other.gt_disparity, frame.gt_disparity)
    assert other.calib == frame.calib
