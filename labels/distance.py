"""The distance classes of obstacle pixels: 1 close (<= close_max), 2 middle (<= middle_max), 3 far.

One rule for the segmenter (`labels.segment`) and for the uncertainty test (`labels.uncertain`),
which asks it at both ends of a pixel's depth interval.
"""

from __future__ import annotations

import numpy as np

from labels.calibration import Calibration
from labels.classes import CLOSE
from labels.config import LabelConfig
from labels.road import rays

__all__ = ["distance_class", "distance_class_at"]


def distance_class(z: np.ndarray, calib: Calibration, config: LabelConfig) -> np.ndarray:
    """(H, W) uint8 1 close, 2 middle, 3 far for depth Z [m] (inf: far), computed in z's dtype.

    config.distance "z" measures Z; "range" the distance to the camera centre, |X| = Z *
    sqrt(u^2 + v^2 + 1), a per-pixel factor from the rays alone.
    """
    dist = z
    if config.distance == "range":
        u, v = (r.astype(z.dtype, copy=False) for r in rays(calib))
        dist = z * np.sqrt(u[None, :] ** 2 + v[:, None] ** 2 + 1)
    as_z = z.dtype.type
    # 1 + (dist > close) + (dist > middle), as uint8 sums of two masks.
    label = (dist > as_z(config.close_max)).view(np.uint8) + np.uint8(CLOSE)
    label += (dist > as_z(config.middle_max)).view(np.uint8)
    return label


def distance_class_at(z: np.ndarray, rows: np.ndarray, cols: np.ndarray, calib: Calibration,
                      config: LabelConfig) -> np.ndarray:
    """(N,) uint8 distance classes of pixels (rows, cols) (N,) at depth z (N,) [m] (inf: far)."""
    dist = z
    if config.distance == "range":
        u, v = (r.astype(z.dtype, copy=False) for r in rays(calib))
        dist = z * np.sqrt(u[cols] ** 2 + v[rows] ** 2 + 1)
    as_z = z.dtype.type
    label = (dist > as_z(config.close_max)).view(np.uint8) + np.uint8(CLOSE)
    label += (dist > as_z(config.middle_max)).view(np.uint8)
    return label
