"""Plausible stereo rigs: the one place that says which baselines, focal lengths and image sizes
a real stereo camera can have.

A calibration far outside these ranges is a typo or a unit error (a baseline in metres written as
5.4e-12, a focal length in metres), and labelling with it quietly gives nonsense (every pixel
ground); so it is refused, naming the file.  The ranges are wide on purpose: from a phone-sized
rig (1 cm baseline) or a thumbnail (10 px focal length) to a survey rig (5 m, 20000 px).
"""

from __future__ import annotations

__all__ = ["BASELINE_M", "FOCAL_PX", "IMAGE_PX", "rig_problem"]

BASELINE_M = (0.01, 5.0)     # stereo baseline, metres
FOCAL_PX = (10.0, 20000.0)   # fx, fy, pixels (KITTI's rig scaled to a 64x32 thumbnail: 37 px)
IMAGE_PX = (32, 20000)       # image width and height, pixels (32: one default quadtree cell)


def _outside(value: float, bounds: tuple[float, float]) -> bool:
    return not bounds[0] <= value <= bounds[1]  # also True for NaN


def rig_problem(fx: float, fy: float, baseline: float, width: int, height: int) -> str | None:
    """What is implausible about this rig (one phrase), or None when every value is in range."""
    if _outside(baseline, BASELINE_M):
        return f"baseline {baseline:.6g} m is outside {BASELINE_M[0]}..{BASELINE_M[1]} m"
    for name, value in (("fx", fx), ("fy", fy)):
        if _outside(value, FOCAL_PX):
            return f"focal length {name}={value:.6g} px is outside {FOCAL_PX[0]:g}..{FOCAL_PX[1]:g} px"
    if _outside(width, IMAGE_PX) or _outside(height, IMAGE_PX):
        return f"image size {width}x{height} px is outside {IMAGE_PX[0]}..{IMAGE_PX[1]} px per side"
    return None
