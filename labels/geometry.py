"""Frame geometry: bring an image to a size the quadtree accepts (multiples of 2**(L-1)).

Default: crop to the largest such size, keeping the bottom rows (the road, where the obstacles that
matter are) and centring horizontally; KITTI's 1242x375 becomes 1216x352 with x0 = 13, y0 = 23.
Alternatively resize the whole image to a given W x H.  Intrinsics follow (`Calibration.crop` /
`Calibration.resize`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from labels.calibration import Calibration
from labels.errors import FrameError

__all__ = ["Geometry", "plan_geometry"]


@dataclass(frozen=True)
class Geometry:
    """How one frame of orig_width x orig_height becomes width x height.

    crop: (x0, y0, w, h) of the kept window in the original image; resized: whether that window
    (then the whole image) is scaled to width x height instead of cut.
    """

    orig_width: int
    orig_height: int
    crop: tuple[int, int, int, int]
    width: int
    height: int
    resized: bool

    def image(self, image: np.ndarray) -> np.ndarray:
        """(H0, W0, C) image -> (height, width, C); area interpolation when resizing."""
        if self.resized:
            return cv2.resize(image, (self.width, self.height), interpolation=cv2.INTER_AREA)
        x0, y0, w, h = self.crop
        return np.ascontiguousarray(image[y0:y0 + h, x0:x0 + w])

    def per_pixel(self, array: np.ndarray) -> np.ndarray:
        """(H0, W0) depth/validity/label -> (height, width); nearest neighbour so values never mix."""
        if self.resized:
            src = array.astype(np.uint8) if array.dtype == bool else array
            out = cv2.resize(src, (self.width, self.height), interpolation=cv2.INTER_NEAREST)
            return out.astype(bool) if array.dtype == bool else out
        x0, y0, w, h = self.crop
        return np.ascontiguousarray(array[y0:y0 + h, x0:x0 + w])

    def calib(self, calib: Calibration) -> Calibration:
        if self.resized:
            return calib.resize(self.width, self.height)
        return calib.crop(*self.crop)


def plan_geometry(width: int, height: int, num_levels: int, resize: tuple[int, int] | None = None) -> Geometry:
    """Plan the crop (or resize) of a width x height image for a quadtree of num_levels levels."""
    cell = 1 << (num_levels - 1)
    if resize is not None:
        rw, rh = resize
        return Geometry(width, height, (0, 0, width, height), rw, rh, True)
    w, h = width - width % cell, height - height % cell
    if w == 0 or h == 0:
        raise FrameError(f"image {width}x{height} is smaller than one {cell}x{cell} quadtree cell")
    return Geometry(width, height, ((width - w) // 2, height - h, w, h), w, h, False)
