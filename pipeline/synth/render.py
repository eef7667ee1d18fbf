"""One synthetic stereo frame: both views, the exact depth, disparity and semantic truth.

The truth comes from the left view's own ray casting: depth is its hit distance, and the semantic
class its hit's kind (road, i.e. the ground plane or a curved road's lanes, strips and flush
aprons; obstacle, i.e. objects, raised sidewalks and kerb faces; sky).  On a curved road the
surface map also says which part of the terrain each pixel is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labels.calibration import Calibration
from pipeline.synth.raycast import GROUND, KERB, SIDEWALK, SKY, Hits, View, cast, make_views
from pipeline.synth.scene import Scene
from pipeline.synth.shading import shade

__all__ = ["RenderedFrame", "render_frame", "SEM_ROAD", "SEM_OBSTACLE", "SEM_SKY", "SURFACE_NAMES"]

SEM_ROAD, SEM_OBSTACLE, SEM_SKY = 0, 1, 2
# Values of RenderedFrame.surface (curved roads): which part of the terrain a pixel sees.
SURFACE_NAMES = {0: "not terrain", 1: "lane", 2: "flush strip or apron", 3: "sidewalk", 4: "kerb face"}


@dataclass(frozen=True)
class RenderedFrame:
    """left, right: (H, W, 3) uint8 RGB; depth: (H, W) float32 metres along the left optical axis
    (inf = sky); semantic: (H, W) uint8 (0 road, 1 obstacle, 2 sky); disp_occ: (H, W) float32 px
    (0 = sky); disp_noc: disp_occ with 0 where the point is hidden from, or outside, the right view;
    surface: None on the flat road, else (H, W) uint8 (SURFACE_NAMES: 1 lane, 2 flush strip or
    apron, both road; 3 sidewalk, 4 kerb face, both obstacles; 0 anything else)."""

    left: np.ndarray
    right: np.ndarray
    depth: np.ndarray
    semantic: np.ndarray
    disp_occ: np.ndarray
    disp_noc: np.ndarray
    surface: np.ndarray | None = None


def render_frame(scene: Scene, calib: Calibration, camera_height: float) -> RenderedFrame:
    """Ray-cast both views of `scene` from the rig (left camera camera_height above the road)."""
    left_view, right_view = make_views(scene, calib, camera_height)
    left_hits, right_hits = cast(scene, left_view), cast(scene, right_view)
    semantic = np.where(left_hits.prim == SKY, SEM_SKY,
                        np.where(left_hits.prim == GROUND, SEM_ROAD, SEM_OBSTACLE)).astype(np.uint8)
    depth = left_hits.t
    with np.errstate(divide="ignore"):
        disp = np.where(np.isfinite(depth), np.float32(calib.fx * calib.baseline) / depth, 0).astype(np.float32)
    return RenderedFrame(
        left=shade(scene, left_view, left_hits), right=shade(scene, right_view, right_hits),
        depth=depth, semantic=semantic, disp_occ=disp, disp_noc=_non_occluded(disp, depth, right_hits.t),
        surface=None if scene.road is None else _surface(scene, left_view, left_hits),
    )


def _surface(scene: Scene, view: View, hits: Hits) -> np.ndarray:
    """The curved road's part under each pixel (SURFACE_NAMES), from the hit's lateral position."""
    lane_l, lane_r = scene.road.lane_limits()
    with np.errstate(invalid="ignore"):  # inf * 0 on sky pixels, which are not terrain
        x = view.origin[0] + hits.t * hits.dirs[0]
    lane = (hits.prim == GROUND) & (x >= -lane_l) & (x <= lane_r)
    out = np.zeros(hits.t.shape, np.uint8)
    out[hits.prim == GROUND] = 2
    out[lane] = 1
    out[hits.prim == SIDEWALK] = 3
    out[hits.prim == KERB] = 4
    return out


def _non_occluded(disp: np.ndarray, depth: np.ndarray, depth_right: np.ndarray) -> np.ndarray:
    """disp where the left point is the surface the right view sees at x - d (same depth within
    3 % + 5 cm, since both cameras share the optical axis direction), else 0."""
    h, w = disp.shape
    cols = np.round(np.arange(w, dtype=np.float32)[None, :] - disp).astype(np.int64)
    inside = (disp > 0) & (cols >= 0) & (cols < w)
    seen = np.take_along_axis(depth_right, np.clip(cols, 0, w - 1), axis=1)
    with np.errstate(invalid="ignore"):  # inf - inf on sky pixels, which `inside` already drops
        visible = inside & (seen >= depth - (0.05 + 0.03 * depth))
    return np.where(visible, disp, 0).astype(np.float32)
