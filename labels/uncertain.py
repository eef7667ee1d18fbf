"""Pixels whose class the depth cannot decide: ignore them instead of guessing.

A depth backend may report, per pixel, a disparity uncertainty sigma [px] (`DepthResult.uncertainty`;
the fused backend does, from the network's left-right consistency, `stereonet.uncertainty`).  A pixel
keeps its label only if the segmenter would give that same label at every disparity within
d +- sigma; otherwise it becomes IGNORE (255).  sigma = 0 leaves a pixel exactly as labelled without
uncertainty, so a backend that reports none, or 0 where it is precise, changes nothing there.

Why ignore rather than guess: a road pixel whose disparity is 2 px off falls outside the ground band
and becomes an obstacle, and the quadtree then splits its cell around it.  Left as ignore, it cannot
break the purity of the cell it lies in, and a pure cell paints it with the cell's class
(`labels.quadtree`), which is how SGBM's holes come out right on the painted leaves.

Exactness: along a pixel's ray the distance classes are monotone in Z and the ground band
|h(Z)| <= ground_tolerance + slope * Z (h linear in Z) is one interval of Z, so testing the two ends of
the depth interval, plus the road's own depth along the ray (and ground_max_depth when set), decides
the whole interval.
"""

from __future__ import annotations

import numpy as np

from labels.config import LabelConfig
from labels.distance import distance_class
from labels.ground import ground_band, height_rate, height_slope
from labels.calibration import Calibration

__all__ = ["ambiguous"]


def ambiguous(depth: np.ndarray, finite: np.ndarray, sigma: np.ndarray, calib: Calibration,
              plane: np.ndarray, config: LabelConfig) -> np.ndarray:
    """(H, W) bool: finite-depth pixels with sigma > 0 whose label is not the same over d +- sigma.

    depth: (H, W) float32 Z [m]; finite: (H, W) bool, pixels with a finite, valid depth; sigma:
    (H, W) float disparity uncertainty [px], >= 0 (inf: anything); plane: (4,) road plane.
    """
    if sigma.shape != depth.shape:
        raise ValueError(f"uncertainty {sigma.shape} does not match depth {depth.shape}")
    unsure = finite & (sigma > 0)
    if not unsure.any():
        return unsure
    fb = np.float64(calib.fx * calib.baseline)
    z = np.where(unsure, depth, 1.0).astype(np.float64)
    s = np.where(unsure, sigma, 0.0).astype(np.float64)
    d = fb / z
    with np.errstate(divide="ignore", invalid="ignore"):
        z_near = fb / (d + s)  # 0 when sigma is inf
        z_far = np.where(d - s > 0, fb / np.maximum(d - s, 1e-12), np.inf)
    along, off = height_rate(calib, plane, np.float64)  # h = Z * along + off
    slope = height_slope(calib, config)

    def band(zz: np.ndarray) -> np.ndarray:
        return ground_band(zz, along, off, slope, config)

    all_ground = band(z_near) & band(z_far)
    some_ground = band(z_near) | band(z_far)
    with np.errstate(divide="ignore", invalid="ignore"):
        z_road = np.where(along > 0, -off / np.where(along > 0, along, 1.0), np.inf)
    for point in (z_road, np.full_like(z, config.ground_max_depth or np.inf)):
        some_ground |= (point >= z_near) & (point <= z_far) & band(point)
    same_distance = distance_class(z_near, calib, config) == distance_class(z_far, calib, config)
    keep = all_ground | (~some_ground & same_distance)
    return unsure & ~keep

