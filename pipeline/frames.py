"""The data types every stage shares: a rectified stereo frame and its calibration.

Only `pipeline.kitti` knows where these come from on disk; every other stage receives them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labels.errors import FrameError

__all__ = ["Calibration", "StereoFrame", "FrameError"]


@dataclass(frozen=True)
class Calibration:
    """Rectified pinhole intrinsics of the left colour camera and the stereo baseline.

    fx, fy, cx, cy in pixels; baseline in metres (> 0); width, height: the image size in pixels
    these intrinsics belong to.  Depth from disparity d (px): Z = fx * baseline / d.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    baseline: float
    width: int
    height: int

    def __post_init__(self) -> None:
        if not (self.fx > 0 and self.fy > 0):
            raise FrameError(f"focal length must be positive, got fx={self.fx}, fy={self.fy}")
        if not self.baseline > 0:
            raise FrameError(f"baseline must be positive, got {self.baseline} m")
        if self.width <= 0 or self.height <= 0:
            raise FrameError(f"image size must be positive, got {self.width}x{self.height}")

    def crop(self, x0: int, y0: int, width: int, height: int) -> "Calibration":
        """Intrinsics of the sub-image [y0:y0+height, x0:x0+width]: the principal point shifts."""
        return Calibration(self.fx, self.fy, self.cx - x0, self.cy - y0, self.baseline, width, height)

    def resize(self, width: int, height: int) -> "Calibration":
        """Intrinsics after resizing the whole image to width x height (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        return Calibration(
            self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5,
            self.baseline, width, height,
        )

    def as_array(self) -> np.ndarray:
        """(5,) float64: fx, fy, cx, cy, baseline (the shards' `calib` row)."""
        return np.array([self.fx, self.fy, self.cx, self.cy, self.baseline], dtype=np.float64)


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
