"""The labels stage's configuration: one frozen dataclass, validated on construction."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, fields
from typing import Any

from labels.errors import LabelConfigError
from labels.geometry import MAX_IMAGE_PIXELS, image_size_problem
from labels.quadtree import quadtree_cell

__all__ = ["LabelConfig", "LabelConfigError", "MAX_FIT_WORK"]

# The RANSAC scores every hypothesis on every sampled point, a (fit_sample, fit_iterations) float32
# array: bounded here (the defaults use 1e5 of it; 2**26 is 256 MiB).  Point counts are bounded by
# the pixel budget (`labels.geometry.MAX_IMAGE_PIXELS`): a frame has no more points.
MAX_FIT_WORK = 1 << 26


@dataclass(frozen=True)
class LabelConfig:
    """How depth becomes the 4-class map (0 ground, 1 close, 2 middle, 3 far, 255 ignore).

    Distances in metres.  Obstacles: close <= close_max < middle <= middle_max < far, measured as
    the optical-axis depth Z (`distance="z"`) or the Euclidean range (`distance="range"`).
    Ground: points within `ground_tolerance + camera_height * disparity_tolerance * Z / (fx * baseline)`
    of the fitted road surface (labels.road; at most kerb_height above it): the second term is the
    height error a disparity error of disparity_tolerance px causes on the road at depth Z (exact
    depth wants ~0.1 px, stereo ~1 px),
    with Z <= ground_max_depth when set (None: the road runs to the horizon; the tolerance is a
    height, i.e. a relative depth error, so it holds at any distance); valid pixels with no finite
    depth are too far to resolve and count as far.
    Road surface (labels.road_fit, docs/ROAD.md): fitted to points with Z in [fit_min_depth,
    fit_max_depth] below the principal row (at most fit_points of them, on a fixed pixel grid),
    inlier band `fit_threshold` + the same disparity term; the rig prior is a level road at
    camera_height; a fit more than max_tilt_deg from level or more than max_height_error from that
    height, or with fewer than min_inliers inliers, is replaced by the prior.  Geometry: crop to multiples of 2**(num_levels-1), or resize to `resize`.
    """

    num_levels: int = field(default=6, metadata={"help": "Quadtree levels L (cells of 2^(L-1) px on top)."})
    close_max: float = field(default=10.0, metadata={"help": "close <= this many metres."})
    middle_max: float = field(default=20.0, metadata={"help": "middle <= this many metres < far."})
    distance: str = field(default="z", metadata={
        "help": "Obstacle distance: z (depth along the optical axis) or range (Euclidean)."})
    ground_tolerance: float = field(default=0.05, metadata={"help": "Metres from the road plane that count as ground."})
    disparity_tolerance: float = field(default=1.0, metadata={"help": "Disparity error (px) tolerated on the road."})
    ground_max_depth: float | None = None
    camera_height: float = field(default=1.65, metadata={"help": "Rig prior: camera height above the road (m)."})
    fit_min_depth: float = 3.0
    fit_max_depth: float = 40.0
    fit_threshold: float = 0.05
    fit_iterations: int = 100
    fit_points: int = 20000
    fit_sample: int = 1000
    min_inliers: int = 200
    max_tilt_deg: float = 10.0
    max_height_error: float = 0.5
    road_knots: tuple[float, ...] = field(default=(5.0, 10.0, 15.0, 20.0, 30.0, 40.0), metadata={
        "help": "Depths (m) of the road profile's knots (labels.road)."})
    road_smoothness: float = field(default=1.0, metadata={
        "help": "Weight of the road profile's slope changes in its fit (0: a free spline)."})
    camber_width: float = field(default=5.0, metadata={"help": "Metres either side of the camera the camber spans."})
    max_camber: float = field(default=0.02, metadata={"help": "Largest |camber| (1/m) a fit may keep."})
    below_weight: float = field(default=2.0, metadata={
        "help": "Cost of a point well below a candidate road plane, in inliers (the road is the lowest surface)."})
    kerb_height: float = field(default=0.08, metadata={
        "help": "Metres above the road that make a surface a kerb or sidewalk, not ground."})
    resize: tuple[int, int] | None = field(default=None, metadata={
        "help": "Resize frames to WIDTHxHEIGHT instead of cropping."})

    def __post_init__(self) -> None:
        if not 1 <= self.num_levels <= 10:
            raise LabelConfigError(f"num_levels must be in 1..10, got {self.num_levels}")
        if not 0 < self.close_max < self.middle_max:
            raise LabelConfigError(f"need 0 < close_max < middle_max, got {self.close_max}, {self.middle_max}")
        if self.distance not in ("z", "range"):
            raise LabelConfigError(f"distance must be 'z' or 'range', got {self.distance!r}")
        for name in ("ground_tolerance", "camera_height", "fit_threshold", "ground_max_depth"):
            value = getattr(self, name)
            if value is None and name == "ground_max_depth":
                continue
            if not (value > 0 and math.isfinite(value)):
                raise LabelConfigError(f"{name} must be a positive finite number, got {value}")
        if not 0 <= self.disparity_tolerance <= 16:
            raise LabelConfigError(f"disparity_tolerance must be within 0..16 px, got {self.disparity_tolerance}")
        if not 0 < self.fit_min_depth < self.fit_max_depth:
            raise LabelConfigError(f"need 0 < fit_min_depth < fit_max_depth, got {self.fit_min_depth}, {self.fit_max_depth}")
        for name in ("fit_iterations", "fit_points", "fit_sample", "min_inliers"):
            if not 1 <= getattr(self, name) <= MAX_IMAGE_PIXELS:
                raise LabelConfigError(f"{name} must be within 1..{MAX_IMAGE_PIXELS} (the pixel budget), "
                                       f"got {getattr(self, name)}")
        if self.fit_sample * self.fit_iterations > MAX_FIT_WORK:
            raise LabelConfigError(f"fit_sample * fit_iterations = {self.fit_sample * self.fit_iterations} is over "
                                   f"{MAX_FIT_WORK} (the RANSAC scores every hypothesis on every sampled point)")
        if not 0 < self.max_tilt_deg < 90 or not self.max_height_error > 0:
            raise LabelConfigError(f"max_tilt_deg must be in (0, 90) and max_height_error > 0, got "
                              f"{self.max_tilt_deg}, {self.max_height_error}")
        knots = tuple(float(k) for k in self.road_knots)
        if len(knots) < 3 or any(not math.isfinite(k) for k in knots) or any(b <= a for a, b in zip(knots, knots[1:])) \
                or knots[0] <= 0:
            raise LabelConfigError(f"road_knots must be 3 or more increasing positive depths, got {self.road_knots}")
        object.__setattr__(self, "road_knots", knots)  # tuples survive JSON as lists
        for name in ("road_smoothness", "below_weight"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise LabelConfigError(f"{name} must be a finite number >= 0, got {getattr(self, name)}")
        for name in ("camber_width", "max_camber", "kerb_height"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise LabelConfigError(f"{name} must be a positive finite number, got {getattr(self, name)}")
        if self.resize is not None:
            cell = quadtree_cell(self.num_levels)
            w, h = self.resize
            if w <= 0 or h <= 0 or w % cell or h % cell:
                raise LabelConfigError(f"resize {w}x{h} must be positive multiples of 2**(num_levels-1) = {cell}")
            problem = image_size_problem(int(w), int(h))
            if problem:
                raise LabelConfigError(f"resize {problem}")
            object.__setattr__(self, "resize", (int(w), int(h)))  # tuples survive JSON as lists

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (resize as [W, H] or None): the provenance recorded in every shard."""
        d = asdict(self)
        d["resize"] = list(self.resize) if self.resize else None
        d["road_knots"] = list(self.road_knots)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "LabelConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise LabelConfigError(f"unknown labels config keys: {sorted(unknown)}")
        d = dict(d)
        if d.get("resize") is not None:
            d["resize"] = tuple(d["resize"])
        return cls(**d)
