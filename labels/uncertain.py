"""Pixels whose class the depth cannot decide: ignore them instead of guessing.

A depth backend may report, per pixel, a disparity uncertainty sigma [px] (`DepthResult.uncertainty`;
the fused backend does, from the network's left-right consistency, `stereonet.uncertainty`).  A pixel
keeps its label only if the segmenter gives that same label at every disparity within d +- sigma;
otherwise it becomes IGNORE (255).  sigma = 0 leaves a pixel exactly as labelled without
uncertainty, so a backend that reports none, or 0 where it is precise, changes nothing there.

Why ignore rather than guess: a road pixel whose disparity is 2 px off falls outside the ground band
and becomes an obstacle, and the quadtree then splits its cell around it.  Left as ignore, it cannot
break the purity of the cell it lies in, and a pure cell paints it with the cell's class
(`labels.quadtree`), which is how SGBM's holes come out right on the painted leaves.

How the interval is tested: the road surface is curved (`labels.road`), so a pixel's height above it
is no longer linear along its ray; the label is evaluated at SAMPLES disparities spread evenly over
[d - sigma, d + sigma] (both ends included; a disparity <= 0 is a point at infinity, far).  A class
boundary that the interval crosses and crosses back between two neighbouring samples, less than
sigma / 4 apart, would be missed; on a surface of the curvature the fit allows that is a sliver.
"""

from __future__ import annotations

import numpy as np

from labels.calibration import Calibration
from labels.classes import GROUND, IGNORE
from labels.config import LabelConfig
from labels.distance import distance_class_at
from labels.road import RoadSurface, height_slope, rays, tolerance
from labels.road_band import road_classes

__all__ = ["ambiguous", "SAMPLES"]

SAMPLES = 9
# A pixel more than OBSTACLE_MARGIN [m] above the road's band at both ends of its interval is an
# obstacle all along it (the surface bends far less than that within one pixel's interval).
OBSTACLE_MARGIN = 0.1


def _classes_at(z: np.ndarray, u: np.ndarray, v: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                calib: Calibration, road: RoadSurface, config: LabelConfig, raised: np.ndarray | None) -> np.ndarray:
    """(N,) uint8 the label the segmenter gives pixels (rows, cols) with rays (u, v) (N,) at depth
    z (N,) [m] (inf: far); raised: (N,) bool, the pixels on raised blocks (labels.road_band), or None."""
    finite = np.isfinite(z)
    zn = np.where(finite, z, 0.0)
    s = zn * v - road.road_y(zn * u, zn)
    ground, unresolved = road_classes(s, zn, height_slope(calib, config), config, raised)
    label = distance_class_at(z, rows, cols, calib, config)
    label[unresolved & finite] = IGNORE
    label[ground & finite] = GROUND
    return label


def ambiguous(depth: np.ndarray, finite: np.ndarray, sigma: np.ndarray, calib: Calibration,
              road: RoadSurface, config: LabelConfig, raised: np.ndarray | None = None) -> np.ndarray:
    """(H, W) bool: finite-depth pixels with sigma > 0 whose label is not the same over d +- sigma.

    depth: (H, W) float32 Z [m]; finite: (H, W) bool, pixels with a finite, valid depth; sigma:
    (H, W) float disparity uncertainty [px], >= 0 (inf: anything); road: the road surface; raised:
    (H, W) bool raised blocks (labels.segment.raised_blocks; measured on the depth, held fixed here).
    """
    if sigma.shape != depth.shape:
        raise ValueError(f"uncertainty {sigma.shape} does not match depth {depth.shape}")
    unsure = finite & (sigma > 0)
    out = np.zeros(depth.shape, bool)
    if not unsure.any():
        return out
    rows, cols = np.nonzero(unsure)
    fb = np.float64(calib.fx * calib.baseline)
    d = fb / depth[rows, cols].astype(np.float64)
    s = sigma[rows, cols].astype(np.float64)
    hopeless = ~np.isfinite(s)  # any disparity at all: no class is certain
    s = np.where(hopeless, 0.0, s)
    u_all, v_all = rays(calib)
    u, v = u_all.astype(np.float64)[cols], v_all.astype(np.float64)[rows]
    near_raised = None if raised is None else raised[rows, cols]

    def depth_at(t: float, d: np.ndarray = d, s: np.ndarray = s) -> np.ndarray:
        dk = d + t * s
        with np.errstate(divide="ignore"):
            return np.where(dk > 0, fb / np.maximum(dk, 1e-12), np.inf)

    # Most unsure pixels are on obstacles, well above the road at both ends of their interval: for
    # them only the distance class can change, and it is monotone in depth, so the ends decide.
    ends = [depth_at(-1.0), depth_at(1.0)]
    obstacle = np.ones(len(d), bool)
    for zk in ends:
        zn = np.where(np.isfinite(zk), zk, 0.0)
        height = zn * v - road.road_y(zn * u, zn)
        obstacle &= np.isfinite(zk) & (height < -(tolerance(zn, height_slope(calib, config), config.ground_tolerance)
                                                  + OBSTACLE_MARGIN))
    differs = hopeless | (obstacle & (distance_class_at(ends[0], rows, cols, calib, config)
                                      != distance_class_at(ends[1], rows, cols, calib, config)))
    near = np.flatnonzero(~obstacle & ~hopeless)
    dn, sn, un, vn, rn, cn = d[near], s[near], u[near], v[near], rows[near], cols[near]
    raised_n = None if near_raised is None else near_raised[near]
    first = None
    for t in np.linspace(-1.0, 1.0, SAMPLES):
        cls = _classes_at(depth_at(t, dn, sn), un, vn, rn, cn, calib, road, config, raised_n)
        if first is None:
            first = cls
        else:
            differs[near] |= cls != first
    out[rows[differs], cols[differs]] = True
    return out
