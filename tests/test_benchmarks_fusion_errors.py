"""benchmarks/fusion_errors.py: the fused map's wrong pixels split by region, and the hole rule's headroom."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from fusion_errors import REGIONS, error_breakdown  # noqa: E402


def test_error_breakdown_splits_the_wrong_pixels_by_region_and_counts_both_wrong_holes():
    # One row of 20 px, truth 4 px.  x 0-1: left of the right image for the network (x - d < 0);
    # x 2-14: trusted (x 2 wrong); x 15-19: a hole where the network answered.
    target = np.full((1, 20), 4.0, np.float32)
    trusted = np.zeros((1, 20), bool)
    trusted[0, 2:15] = True
    net = np.full((1, 20), 4.0, np.float32)
    net[0, :2] = 10
    net[0, 17:] = 12
    fill = np.full((1, 20), 4.0, np.float32)
    fill[0, [15, 16, 18, 19]] = 12
    took = np.zeros((1, 20), bool)
    took[0, 16:18] = True  # x 16: the right pick (network); x 17: the wrong one (network, the fill was right)
    fused = np.where(took, net, fill)
    fused[0, 2] = 50  # a wrong trusted match
    fused[0, 0] = 10  # a wrong border guess
    fused[0, 15] = 20  # neither the network nor the fill: an unchecked match (wrong; the network was right)
    pick = fused.copy()
    fused[0, 18] = 4  # the hole median made x 18 right ...
    fused[0, 16] = 20  # ... and x 16 wrong, counted in the region its pick names (the network)
    out = error_breakdown(fused, pick, trusted, took, net, fill, target, np.ones((1, 20), bool))
    assert out["trusted"] == 0.05 and out["border"] == 0.05
    assert out["hole_network"] == 0.1  # x 16 (made wrong by the median), x 17
    assert out["hole_fill"] == 0.05  # x 19: the fill kept, wrong (x 18 the median made right)
    assert out["hole_unchecked"] == 0.05 and out["rest"] == 0.0
    assert out["hole_oracle"] == 0.1  # x 18, 19: both candidates wrong; x 15-17 had a right one
    assert np.isclose(out["d1_all"], sum(out[r] for r in REGIONS))
    assert out["median_fixed"] == 0.05 and out["median_broke"] == 0.05


def test_error_breakdown_counts_only_pixels_with_a_target():
    target = np.full((1, 4), 20.0, np.float32)
    trusted = np.array([[True, True, False, False]])
    net = np.full((1, 4), 20.0, np.float32)
    fused = np.array([[50, 20, 20, 20]], np.float32)
    valid = np.array([[False, True, True, True]])  # the wrong trusted pixel has no target
    out = error_breakdown(fused, fused, trusted, np.zeros((1, 4), bool), net, fused, target, valid)
    assert out["d1_all"] == 0.0 and out["trusted"] == 0.0
