"""Which heights above or below the road surface are ground: the band, kerbs, raised blocks.

One rule for the segmenter (`labels.segment`) and for the uncertainty test (`labels.uncertain`),
which asks it at several depths along each uncertain pixel's ray.
"""

from __future__ import annotations

import numpy as np

from labels.config import LabelConfig
from labels.road import tolerance

__all__ = ["road_classes", "raised_blocks", "RAISED_BLOCK", "NEAR_ROAD"]

# Raised surfaces are found on blocks of RAISED_BLOCK x RAISED_BLOCK pixels (the quadtree's 16 px level)
# from the pixels within NEAR_ROAD kerb heights of the road: the road, kerbs and sidewalks, not the
# bodies of obstacles.
RAISED_BLOCK = 16
NEAR_ROAD = 3.0


def raised_blocks(s: np.ndarray, finite: np.ndarray, config: LabelConfig) -> np.ndarray:
    """(H, W) bool: pixels of blocks that lie on a surface raised above the road by a kerb.

    s: (H, W) signed road heights [m] (> 0 below the road); finite: pixels with a depth.  A block's
    height is the median of its pixels within NEAR_ROAD * kerb_height of the road (at least 4 of
    them); it is raised when that median is more than half a kerb above the road: nearer a kerb's
    top than the road.  One pixel's height is as noisy as its depth; the median of a block's is not,
    so a sidewalk whose pixels scatter into the ground band still shows as a raised block.
    """
    b = RAISED_BLOCK
    h, w = s.shape
    hb, wb = h // b, w // b
    out = np.zeros(s.shape, bool)
    if not (hb and wb):
        return out
    near = finite & (np.abs(s) <= NEAR_ROAD * config.kerb_height)
    heights = np.where(near, s, np.nan)[:hb * b, :wb * b].astype(np.float32)
    blocks = heights.reshape(hb, b, wb, b).transpose(0, 2, 1, 3).reshape(hb, wb, b * b)
    enough = near[:hb * b, :wb * b].reshape(hb, b, wb, b).sum(axis=(1, 3)) >= 4
    blocks = np.where(enough[..., None], blocks, np.float32(0))  # nanmedian of an all-nan block warns
    raised = enough & (np.nanmedian(blocks, axis=-1) < -0.5 * config.kerb_height)
    out[:hb * b, :wb * b] = np.repeat(np.repeat(raised, b, axis=0), b, axis=1)
    return out


def road_classes(s: np.ndarray, z: np.ndarray, slope: float, config: LabelConfig,
                 raised: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(ground, unresolved) bool masks from signed heights s [m] (> 0 below the road) at depth z [m].

    The band tol = ground_tolerance + slope * z is what the depth's own error allows on the road.
    Below the road, all of it is ground.  Above it, only up to kerb_height: a surface higher than a
    kerb (a sidewalk, the foot of an obstacle) is not where the vehicle drives.  Where the band is
    wider than a kerb (far away with stereo), a point between kerb_height and tol above the road may
    be either: `unresolved`, labelled ignore rather than guessed.  raised (same shape as s, or None):
    pixels on a raised block (`raised_blocks`); there a point above the road is not ground.
    """
    with np.errstate(invalid="ignore"):
        tol = tolerance(z, slope, config.ground_tolerance)
        above = np.minimum(tol, z.dtype.type(config.kerb_height))
        ground = (s <= tol) & (s >= -above)
        unresolved = (s < -above) & (s >= -tol)
        if raised is not None:
            ground &= ~(raised & (s < 0))
    if config.ground_max_depth is not None:
        far = z > z.dtype.type(config.ground_max_depth)
        ground &= ~far
        unresolved &= ~far
    return ground, unresolved
