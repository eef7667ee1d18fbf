"""The segmenter: depth + validity + intrinsics + config -> the 4-class reference map.

0 ground (on the road surface, `labels.road`), then every other valid pixel by distance: 1 close
(<= close_max), 2 middle (<= middle_max), 3 far; 255 ignore where there is no valid depth, where a
surface above the road cannot be told from the road by the depth (`pixel_classes`), and where a
backend's disparity uncertainty leaves the class undecided (labels.uncertain).
"""

from __future__ import annotations

import numpy as np

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.distance import distance_class
from labels.errors import LabelsError
from labels.quadtree import GROUND, IGNORE
from labels.road import RoadSurface, height_slope
from labels.road_band import raised_blocks, road_classes
from labels.road_fit import fit_road
from labels.uncertain import ambiguous

__all__ = ["SegmentError", "segment", "segment_depth"]


class SegmentError(LabelsError, ValueError):
    """Depth, validity and calibration that do not fit together (the message names the shapes)."""


def _check(depth: np.ndarray, valid: np.ndarray, calib: Calibration) -> None:
    if depth.ndim != 2 or valid.shape != depth.shape or valid.dtype != bool:
        raise SegmentError(f"depth {depth.shape} {depth.dtype} and valid {valid.shape} {valid.dtype} "
                           "must be (H, W) float and (H, W) bool")
    if (calib.width, calib.height) != (depth.shape[1], depth.shape[0]):
        raise SegmentError(f"calibration is for {calib.width}x{calib.height}, depth is "
                           f"{depth.shape[1]}x{depth.shape[0]}")


def segment(depth: np.ndarray, valid: np.ndarray, calib: Calibration, road: RoadSurface,
            config: LabelConfig, uncertainty: np.ndarray | None = None) -> np.ndarray:
    """Label every pixel given the road surface.

    depth: (H, W) float Z in metres (inf allowed: too far to resolve); valid: (H, W) bool; road: the
    fitted surface (labels.road_fit.fit_road); uncertainty: None, or (H, W) float disparity sigma [px]
    of a backend that reports one: a pixel whose label changes within d +- sigma becomes ignore
    (labels.uncertain).  Returns (H, W) uint8 in {0, 1, 2, 3, 255}.
    """
    _check(depth, valid, calib)
    # A pixel that is valid but has no finite depth (inf, nan) is too far to resolve: far, never ground.
    finite = valid & np.isfinite(depth)
    z = np.where(finite, depth, np.float32(np.inf)).astype(np.float32, copy=False)
    label = distance_class(z, calib, config)
    zn = np.where(finite, z, np.float32(0))
    s = road.signed_height(zn, calib)
    raised = raised_blocks(s, finite, config)
    slope = height_slope(calib, config)
    ground, unresolved = road_classes(s, zn, slope, config, raised)
    ground &= finite
    if slope * calib.fy < 0.5 and ground.any():  # precise depth: the wall test below
        # The road's own height noise, measured on the band (robust sigma of a half-normal |s|).
        noise = 1.4826 * float(np.median(np.abs(s[ground])))
        ground &= ~_rising(s, zn, finite, calib, noise)
    label[ground] = GROUND
    label[unresolved & finite & ~ground] = IGNORE
    label[~valid] = IGNORE
    if uncertainty is not None:
        label[ambiguous(z, finite, uncertainty, calib, road, config, raised)] = IGNORE
    return label


def _rising(height: np.ndarray, z: np.ndarray, finite: np.ndarray, calib: Calibration,
            noise: float) -> np.ndarray:
    """(H, W) bool: pixels on a surface that rises like a wall, not like the road.

    height: (H, W) signed road height [m]; z: (H, W) depth [m], 0 where not finite; noise: the
    road's measured height noise [m].  One image row up, a vertical surface at depth Z gains Z / fy
    metres of height while the road stays on its surface.  The band `ground_tolerance` above the road
    thus also holds the bottom centimetres of every obstacle standing on it (on synthetic scenes with
    exact depth: all of the gt labels' obstacle errors, 0 to 5.4 cm up); a pixel whose neighbour above
    is more than half a wall's step higher or lower is on such a face.  The test is used only where
    half a step exceeds three standard deviations of the difference of two road heights
    (3 * sqrt(2) * noise), so the road's own noise cannot trip it: with exact depth that is
    everywhere, with LiDAR GT (centimetres of noise) almost nowhere, and with stereo's ~1 px
    disparity tolerance the caller does not run it at all (`segment`).
    """
    rising = np.zeros(height.shape, bool)
    half_step = z[1:] * np.float32(0.5 / calib.fy)
    step = np.abs(height[:-1] - height[1:])
    rising[1:] = (step > half_step) & (half_step > np.float32(3 * np.sqrt(2) * noise)) & finite[:-1] & finite[1:]
    return rising


def segment_depth(depth: np.ndarray, valid: np.ndarray, calib: Calibration, config: LabelConfig,
                  uncertainty: np.ndarray | None = None) -> tuple[np.ndarray, RoadSurface]:
    """Fit the road surface, then label: returns ((H, W) uint8 map, RoadSurface).  Deterministic:
    the same depth gives the same map whatever the frame is called.

    uncertainty: as in `segment`; the road is then fitted only on the pixels whose sigma is within
    the config's disparity_tolerance, the precision its inlier band is set for (a dense backend's
    fills and guesses would otherwise pull the surface).
    """
    _check(depth, valid, calib)
    finite = valid & np.isfinite(depth)
    fit_on = finite if uncertainty is None else finite & (uncertainty <= config.disparity_tolerance)
    road = fit_road(depth, fit_on, calib, config)
    return segment(depth, valid, calib, road, config, uncertainty), road
