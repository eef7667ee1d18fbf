"""The real frames with GT disparity in ../shared/realdata, by name, for the benchmarks.

The six KITTI frames (2015 000000, 000001, 000002, 000005; 2012 000000, 000070) are the frames to report
real-frame depth and label numbers on, one row each (../shared/realdata/README.md); Middlebury 2003
Cones and Teddy add two indoor pairs without metric calibration (disparity scores only).  These
frames' GT only scores: no recipe of this repository trains or tunes on them.

    from real_frames import KITTI_FRAMES, load_real_frame, real_frame_names
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from labels.calibration import Calibration
from pipeline.base.frames import StereoFrame
from pipeline.inputs.manifest import manifest_or_root

__all__ = ["REALDATA", "ODOMETRY_ROOT", "KITTI_FRAMES", "MIDDLEBURY_FRAMES", "real_frame_names", "load_real_frame",
           "metric"]

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
# The 20 consecutive unlabelled pairs of KITTI odometry sequence 00: the real frames without GT that
# GT-free choices are checked on.
ODOMETRY_ROOT = REALDATA / "kitti-odometry00-ChenJiahao-SLAM-Demo"
# name: (root folder, frame_id in that root's manifest)
KITTI_FRAMES = {
    "KITTI 2015 000000": ("kitti2015-000000-000001-PracticalDeepStereo", "stereo2015_training_000000"),
    "KITTI 2015 000001": ("kitti2015-000000-000001-PracticalDeepStereo", "stereo2015_training_000001"),
    "KITTI 2015 000002": ("kitti2015-000002-SegStereo", "stereo2015_training_000002"),
    "KITTI 2015 000005": ("kitti2015-huyaoyu-Tutorial2020_Stereo", "stereo2015_training_000005"),
    "KITTI 2012 000000": ("kitti2012-000000-PracticalDeepStereo", "stereo2012_training_000000"),
    "KITTI 2012 000070": ("kitti2012-000070-rob501", "stereo2012_training_000070"),
}
MIDDLEBURY = REALDATA / "middlebury2003-beaupreda-semi-global-matching"
MIDDLEBURY_FRAMES = {"Middlebury Cones": "cones", "Middlebury Teddy": "teddy"}


def real_frame_names(kitti_only: bool = False) -> list[str]:
    """Every frame name, KITTI first (the Middlebury pairs unless `kitti_only`)."""
    return list(KITTI_FRAMES) + ([] if kitti_only else list(MIDDLEBURY_FRAMES))


def metric(name: str) -> bool:
    """Whether the frame has a metric calibration (depth errors make sense): KITTI only."""
    return name in KITTI_FRAMES


def kitti_root(name: str) -> Path:
    return REALDATA / KITTI_FRAMES[name][0]


def _middlebury(name: str) -> StereoFrame:
    """Cones / Teddy quarter size; GT = value / 4 px.  The calibration is a placeholder (no metric use)."""
    folder = MIDDLEBURY / MIDDLEBURY_FRAMES[name]
    left = cv2.imread(str(folder / "im2.png"))[..., ::-1].copy()
    right = cv2.imread(str(folder / "im6.png"))[..., ::-1].copy()
    gt = cv2.imread(str(folder / "disp2.png"), cv2.IMREAD_GRAYSCALE).astype(np.float32) / 4.0
    h, w = gt.shape
    return StereoFrame(f"middlebury_{MIDDLEBURY_FRAMES[name]}", "middlebury", left, right,
                       Calibration(1, 1, w / 2, h / 2, 1, w, h), gt)


def load_real_frame(name: str) -> StereoFrame:
    """The StereoFrame (with GT disparity) of frame `name`; SystemExit naming the folder if missing."""
    if name in MIDDLEBURY_FRAMES:
        if not MIDDLEBURY.is_dir():
            raise SystemExit(f"{MIDDLEBURY}: not found (see ../shared/realdata/README.md)")
        return _middlebury(name)
    if name not in KITTI_FRAMES:
        raise SystemExit(f"unknown real frame {name!r}; choose from {real_frame_names()}")
    root, frame_id = kitti_root(name), KITTI_FRAMES[name][1]
    if not root.is_dir():
        raise SystemExit(f"{root}: not found (see ../shared/realdata/README.md)")
    man = manifest_or_root(root)
    ids = [str(f) for f in man.rows["frame_id"]]
    if frame_id not in ids:
        raise SystemExit(f"{root}: has no frame {frame_id} (it has {ids})")
    return man.load_frame(ids.index(frame_id))
