"""benchmarks/bench_ground_plane.py's height panel: a pixel's colour says how far its depth puts it
above or below the plane (the figure beside the plane tables in docs/BENCHMARKS.md)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from labels.calibration import Calibration

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_ground_plane import HEIGHT_RANGE, height_panel  # noqa: E402


def test_height_panel_colours_on_above_below_and_unknown():
    calib = Calibration(fx=700.0, fy=700.0, cx=32.0, cy=8.0, baseline=0.54, width=64, height=32)
    plane = np.array([0.0, 1.0, 0.0, -1.65])  # level road 1.65 m under the camera
    row = 24  # below the principal row: the ray meets the road at Z = 1.65 * fy / (row - cy)
    z_road = 1.65 * calib.fy / (row - calib.cy)
    depth = np.full((32, 64), np.inf, np.float32)
    depth[row, 10] = z_road  # on the plane
    depth[row, 20] = z_road * (1.65 - 0.5) / 1.65  # 50 cm above it (nearer along the same ray)
    depth[row, 30] = z_road * (1.65 + 0.5) / 1.65  # 50 cm below it
    rgb = height_panel(depth, calib, plane)
    on, above, below, unknown = rgb[row, 10], rgb[row, 20], rgb[row, 30], rgb[row, 40]
    assert HEIGHT_RANGE < 0.5
    assert on[1] > 200 and on[1] > on[0]  # the middle of the scale: green
    assert above[0] > 100 and above[2] < 50  # red: above the range
    assert below[2] > 100 and below[0] < 50  # blue: below it
    assert not unknown.any()  # no finite depth: black
