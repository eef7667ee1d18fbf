"""The record every stage of the pipeline shares: a rectified stereo frame (images, GT, calibration).

Only `pipeline.inputs.kitti` knows where frames come from on disk; every other stage receives them.  The
camera record inside it, `Calibration`, lives one floor down in `labels.calibration` (the labeller
needs it without knowing about frames).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labels.calibration import Calibration
from labels.errors import FrameError

__all__ = ["StereoFrame"]


@dataclass(frozen=True)
class StereoFrame:
    """One rectified stereo pair.

    left, right: (H, W, 3) uint8 RGB.  gt_disparity: (H, W) float32 pixels of the left view,
    0 where there is no ground truth, or None when the frame has none.  frame_id is stable and
    file-name safe (e.g. `2011_09_26_drive_0001_sync_0000000005`, `stereo2015_training_000005`).
    """

    frame_id: str
    layout: str
    left: np.ndarray
    right: np.ndarray
    calib: Calibration
    gt_disparity: np.ndarray | None = None
    date: str = ""
    drive: str = ""
    frame: str = ""

    def __post_init__(self) -> None:
        if self.left.shape != self.right.shape:
            raise FrameError(
                f"{self.frame_id}: left/right size mismatch {self.left.shape} vs {self.right.shape}"
            )
        if self.left.ndim != 3 or self.left.shape[2] != 3 or self.left.dtype != np.uint8:
            raise FrameError(f"{self.frame_id}: images must be (H, W, 3) uint8, got {self.left.shape} {self.left.dtype}")
        h, w = self.left.shape[:2]
        if (self.calib.width, self.calib.height) != (w, h):
            raise FrameError(
                f"{self.frame_id}: calibration is for {self.calib.width}x{self.calib.height}, image is {w}x{h}"
            )
        if self.gt_disparity is not None and self.gt_disparity.shape != (h, w):
            raise FrameError(f"{self.frame_id}: GT disparity {self.gt_disparity.shape} does not match image {h}x{w}")
