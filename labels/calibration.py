"""The camera record: rectified pinhole intrinsics of the left colour camera and the stereo baseline.

Pure data (numpy only), so that the labeller (`labels.geometry`, `labels.ground`, `labels.segment`)
and the pipeline's readers share one type without the labels floor importing the pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labels.errors import FrameError

__all__ = ["Calibration"]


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
