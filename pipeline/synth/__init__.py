"""Synthetic KITTI-format road scenes: the project's embedded data set (tests, demo, benchmarks).

`write_synth(out, SynthConfig(...))` renders a KITTI root; `load_truth(root, frame_id)` returns the
exact depth and semantic truth written beside it in `gt/`; with `road="curved"` the ground is a
`Road` (camber, grade change, kerbs) and `load_surface` says which part of it each pixel sees.
"""

from pipeline.synth.config import KITTI_RIG, SYNTH_LAYOUTS, SynthConfig, SynthError
from pipeline.synth.render import SEM_OBSTACLE, SEM_ROAD, SEM_SKY, SURFACE_NAMES, RenderedFrame, render_frame
from pipeline.synth.road import ROAD_MODELS, Road
from pipeline.synth.truth import load_road, load_surface, load_truth
from pipeline.synth.writer import frame_plan, write_synth

FLOOR = "formats"

__all__ = [
    "SynthConfig", "SynthError", "SYNTH_LAYOUTS", "KITTI_RIG", "write_synth", "load_truth",
    "frame_plan", "render_frame", "RenderedFrame", "SEM_ROAD", "SEM_OBSTACLE", "SEM_SKY",
    "ROAD_MODELS", "Road", "load_road", "load_surface", "SURFACE_NAMES",
]
