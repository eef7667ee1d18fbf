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
from labels.quadtree import quadtree_cell

__all__ = ["Geometry", "plan_geometry", "floor_to_cell", "crop_to", "MAX_IMAGE_SIDE", "MAX_IMAGE_PIXELS",
           "image_size_problem"]

# The pixel budget of every image qseg reads or makes (a file's header is checked against it before
# decoding, --resize and synth --size too): a 1242x375 KITTI frame is 0.47 Mpx, 8192x8192 67 Mpx
# (0.2 GB as RGB, 0.27 GB as float32 depth); a header claiming 20000x20000 would need 1.2 GB as RGB
# before a single label is made, and one claiming 100000x100000 30 GB.
MAX_IMAGE_SIDE = 16384
MAX_IMAGE_PIXELS = 8192 * 8192


def image_size_problem(width: int, height: int) -> str | None:
    """Why a width x height image is outside the pixel budget, or None when it fits."""
    if not (1 <= width <= MAX_IMAGE_SIDE and 1 <= height <= MAX_IMAGE_SIDE):
        return f"{width}x{height} px: each side must be within 1..{MAX_IMAGE_SIDE}"
    if width * height > MAX_IMAGE_PIXELS:
        return (f"{width}x{height} px ({width * height / 1e6:.0f} Mpx) is over the pixel budget of "
                f"{MAX_IMAGE_PIXELS / 1e6:.0f} Mpx (8192x8192)")
    return None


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


def floor_to_cell(width: int, height: int, num_levels: int) -> tuple[int, int]:
    """(W, H) floored to multiples of the top quadtree cell (0 where the image holds no cell)."""
    cell = quadtree_cell(num_levels)
    return width - width % cell, height - height % cell


def crop_to(width: int, height: int, target: tuple[int, int]) -> Geometry:
    """The crop rule: keep the bottom `th` rows (the road, where the obstacles that matter are) and
    the `tw` columns centred horizontally (the odd column, if any, is dropped on the left)."""
    tw, th = target
    return Geometry(width, height, ((width - tw) // 2, height - th, tw, th), tw, th, False)


def plan_geometry(width: int, height: int, num_levels: int, resize: tuple[int, int] | None = None) -> Geometry:
    """Plan the crop (or resize) of a width x height image for a quadtree of num_levels levels."""
    cell = quadtree_cell(num_levels)
    if resize is not None:
        rw, rh = resize
        return Geometry(width, height, (0, 0, width, height), rw, rh, True)
    w, h = floor_to_cell(width, height, num_levels)
    if w == 0 or h == 0:
        raise FrameError(f"image {width}x{height} is smaller than one {cell}x{cell} quadtree cell")
    return crop_to(width, height, (w, h))
