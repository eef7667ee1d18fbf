"""The synthetic scene generator's configuration (frozen, validated once at the edge)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

from labels.calibration import Calibration
from pipeline.base.errors import PipelineError
from pipeline.synth.road import ROAD_MODELS

__all__ = ["SynthConfig", "SynthError", "SYNTH_LAYOUTS", "KITTI_RIG", "ROAD_MODELS"]

SYNTH_LAYOUTS = ("raw", "stereo2015")
# KITTI's rectified colour cameras (2011_09_26): intrinsics at the native 1242x375 size.
KITTI_RIG = Calibration(fx=721.5377, fy=721.5377, cx=609.5593, cy=172.854, baseline=0.5327, width=1242, height=375)


class SynthError(PipelineError, ValueError):
    """A bad synthetic-scene setting (message names the value)."""


@dataclass(frozen=True)
class SynthConfig:
    """What to render.

    frames: total frames; layout: 'raw' (frames spread over `drives` drives of one date) or
    'stereo2015' (training/ frames); width, height: pixels (intrinsics scale with them); seed: same
    seed, same bytes.  drives: 0 picks max(3, ceil(frames / 10)) capped at `frames`, so that a
    drive-disjoint train/val/test split exists.  pitch_std_deg / roll_std_deg: per-frame camera
    attitude jitter (degrees, clipped at 3 sigma); camera_height (m) above the road; baseline (m).
    road: 'flat' (the plane Y = 0, the scenes written before this option existed, byte for byte)
    or 'curved' (per scene a random camber, grade change and kerbs up to sidewalks: `road.Road`).
    """

    frames: int = field(default=8, metadata={"help": "Number of stereo frames."})
    layout: str = field(default="raw", metadata={"help": "KITTI layout to write."})
    width: int = 1242
    height: int = 375
    seed: int = field(default=0, metadata={"help": "Same seed, same bytes."})
    drives: int = field(default=0, metadata={
        "help": "raw: number of drives the frames are spread over (0 = max(3, frames/10))."})
    pitch_std_deg: float = 0.6
    roll_std_deg: float = 0.4
    yaw_std_deg: float = 1.0
    camera_height: float = 1.65
    baseline: float = KITTI_RIG.baseline
    road: str = field(default="flat", metadata={
        "help": "Road surface: flat (one plane) or curved (per scene camber, grade change, kerbs and sidewalks)."})

    def __post_init__(self) -> None:
        if self.frames < 1:
            raise SynthError(f"frames must be >= 1, got {self.frames}")
        if self.layout not in SYNTH_LAYOUTS:
            raise SynthError(f"layout {self.layout!r}: synth writes one of {', '.join(SYNTH_LAYOUTS)}")
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise SynthError(f"size {self.width}x{self.height}: each side must be within 16..8192 px")
        if self.drives < 0 or self.drives > self.frames:
            raise SynthError(f"drives must be within 0..frames ({self.frames}), got {self.drives}")
        if self.layout != "raw" and self.drives not in (0, 1):
            raise SynthError(f"drives={self.drives}: only the raw layout has drives")
        for name in ("pitch_std_deg", "roll_std_deg", "yaw_std_deg"):
            if not 0 <= getattr(self, name) <= 5:
                raise SynthError(f"{name} must be within 0..5 degrees, got {getattr(self, name)}")
        if not 0.3 <= self.camera_height <= 5:
            raise SynthError(f"camera_height must be within 0.3..5 m, got {self.camera_height}")
        if not 0.05 <= self.baseline <= 2:
            raise SynthError(f"baseline must be within 0.05..2 m, got {self.baseline}")
        if self.seed < 0:
            raise SynthError(f"seed must be >= 0, got {self.seed}")
        if self.road not in ROAD_MODELS:
            raise SynthError(f"road {self.road!r}: synth draws one of {', '.join(ROAD_MODELS)}")

    @property
    def num_drives(self) -> int:
        if self.layout != "raw":
            return 1
        if self.drives:
            return self.drives
        return min(self.frames, max(3, math.ceil(self.frames / 10)))

    def calibration(self) -> Calibration:
        """KITTI's rig scaled to width x height (fx = 721.5377 * W / 1242), this config's baseline."""
        scaled = KITTI_RIG.resize(self.width, self.height)
        return Calibration(scaled.fx, scaled.fy, scaled.cx, scaled.cy, self.baseline, self.width, self.height)

    def to_dict(self) -> dict[str, Any]:
        """The fields as a dict; a flat road is left out, so that the default writes the same
        gt/synth.json (and config hash) as before the road option existed."""
        out = asdict(self)
        if out["road"] == "flat":
            del out["road"]
        return out
