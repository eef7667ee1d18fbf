"""benchmarks/bench_ground_plane.py's pieces: the height panel (a pixel's colour says how far its depth
puts it above or below the road; the figure beside the road tables in docs/BENCHMARKS.md), and a road
surface against its least-squares plane."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.road import SURFACE, RoadSurface, prior_surface

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_ground_plane import HEIGHT_RANGE, height_panel, off_plane_cm, plane_road, road_summary  # noqa: E402

CONFIG = LabelConfig()


def test_height_panel_colours_on_above_below_and_unknown():
    calib = Calibration(fx=700.0, fy=700.0, cx=32.0, cy=8.0, baseline=0.54, width=64, height=32)
    road = prior_surface(CONFIG)  # level road 1.65 m under the camera
    row = 24  # below the principal row: the ray meets the road at Z = 1.65 * fy / (row - cy)
    z_road = 1.65 * calib.fy / (row - calib.cy)
    depth = np.full((32, 64), np.inf, np.float32)
    depth[row, 10] = z_road  # on the road
    depth[row, 20] = z_road * (1.65 - 0.5) / 1.65  # 50 cm above it (nearer along the same ray)
    depth[row, 30] = z_road * (1.65 + 0.5) / 1.65  # 50 cm below it
    rgb = height_panel(depth, calib, road)
    on, above, below, unknown = rgb[row, 10], rgb[row, 20], rgb[row, 30], rgb[row, 40]
    assert HEIGHT_RANGE < 0.5
    assert on[1] > 200 and on[1] > on[0]  # the middle of the scale: green
    assert above[0] > 100 and above[2] < 50  # red: above the range
    assert below[2] > 100 and below[0] < 50  # blue: below it
    assert not unknown.any()  # no finite depth: black


def test_a_cambered_rising_road_leaves_its_plane_and_the_plane_road_does_not():
    knots = np.asarray(CONFIG.road_knots)
    crest = RoadSurface(knots, 1.6 - 0.02 * knots + 0.001 * (knots - 20) ** 2, 0.01, -0.01, CONFIG.camber_width,
                        SURFACE, 500)
    flat = plane_road(crest, CONFIG)
    assert np.allclose(flat.plane, crest.plane, atol=1e-9)  # the same least-squares plane
    assert off_plane_cm(flat) < 1e-6
    assert off_plane_cm(crest) > 5  # 25 cm of crown at 5 m each side, a profile 40 cm off a line
    s = road_summary(flat)
    assert s["source"] == "plane" and np.isclose(s["roll_deg"], np.degrees(np.arctan2(flat.plane[0], flat.plane[1])),
                                                 atol=1e-3)
