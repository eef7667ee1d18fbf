"""benchmarks/bench_label_ceiling.py's pieces: the GT depth swapped in, the road's disparity error,
the plane jitter, labels with a given road against labels with their own, and the stability check
(the frame renamed into another layout, 1 % of its pixels dropped)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.road import SURFACE, surface_from_plane

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_label_ceiling import (  # noqa: E402
    DROP_SHARE, LabelInput, agreement, drop_pixels, painted_leaves, plane_jitter, road_disparity_error, stability,
    with_reference_depth)

CALIB = Calibration(fx=700.0, fy=700.0, cx=64.0, cy=8.0, baseline=0.5, width=128, height=64)


def flat_road(height: float = 1.65) -> np.ndarray:
    """(64, 128) float32 depth of a level road `height` m under the camera, inf above the horizon."""
    rows = np.arange(CALIB.height, dtype=np.float64)[:, None] - CALIB.cy
    with np.errstate(divide="ignore"):
        z = np.where(rows > 0, height * CALIB.fy / np.maximum(rows, 1e-9), np.inf)
    return np.broadcast_to(z, (CALIB.height, CALIB.width)).astype(np.float32)


def test_reference_depth_replaces_the_scored_depth_only_where_the_reference_has_one():
    scored = LabelInput(np.full((2, 3), 10, np.float32), np.array([[1, 1, 0], [1, 0, 0]], bool),
                        np.full((2, 3), 2, np.float32), CALIB)
    ref_valid = np.array([[1, 0, 1], [0, 0, 0]], bool)
    reference = LabelInput(np.full((2, 3), 20, np.float32), ref_valid, None, CALIB)
    out = with_reference_depth(scored, reference)
    assert out.depth.tolist() == [[20, 10, 20], [10, 10, 10]]
    assert out.valid.tolist() == [[True, True, True], [True, False, False]]
    assert out.sigma.tolist() == [[0, 2, 0], [2, 2, 2]]  # the reference's depth is exact: sigma 0
    assert scored.depth[0, 0] == 10  # the input is not changed


def test_road_error_counts_only_trusted_pixels_on_the_reference_ground():
    fb = CALIB.fx * CALIB.baseline
    ref_depth = np.full((1, 4), fb / 20, np.float32)  # disparity 20 px everywhere
    scored_depth = (fb / np.array([[20.3, 20.9, 25.0, 30.0]])).astype(np.float32)  # errors 0.3, 0.9, 5, 10 px
    sigma = np.array([[0, 0, 0, 3]], np.float32)  # the last is the network's: not SGBM's trusted match
    label = np.array([[0, 0, 1, 0]], np.uint8)  # the third is an obstacle in the reference
    valid = np.ones((1, 4), bool)
    err = road_disparity_error(LabelInput(scored_depth, valid, sigma, CALIB),
                               LabelInput(ref_depth, valid, None, CALIB), label)
    assert err["pixels"] == 2
    assert np.isclose(err["median"], 0.6, atol=1e-3)
    assert err["within_0.5"] == 0.5 and err["within_1"] == 1.0


def test_plane_jitter_is_zero_for_one_plane_and_measures_a_height_step():
    still = np.tile([0.0, 1.0, 0.0, -1.65], (5, 1))
    assert plane_jitter(still) == {"height_cm": 0.0, "pitch_deg": 0.0, "roll_deg": 0.0}
    steps = still.copy()
    steps[1::2, 3] = -1.67  # 2 cm up and down, frame after frame
    jitter = plane_jitter(steps)
    assert np.isclose(jitter["height_cm"], 2.0) and jitter["pitch_deg"] == 0.0


def test_a_given_road_changes_the_labels_and_the_own_fit_finds_the_road():
    depth = flat_road()
    x = LabelInput(depth, np.isfinite(depth), None, CALIB)
    config = LabelConfig(num_levels=3, disparity_tolerance=0.1, min_inliers=50)
    own, own_leaves = painted_leaves(x, config)
    road = np.isfinite(depth) & (depth <= 40)
    assert (own[road] == 0).all()  # the fitted plane is the road: all ground
    assert own_leaves.shape == own.shape
    lifted, _ = painted_leaves(x, config, road=surface_from_plane(config, 1.2, 0.0, 0.0, SURFACE, 1))
    assert (lifted[road] != 0).mean() > 0.9  # a road 45 cm too high leaves the road above the band


def test_a_drop_removes_one_percent_of_the_valid_pixels_and_only_those():
    depth = flat_road()
    x = LabelInput(depth, np.isfinite(depth), None, CALIB)
    dropped = drop_pixels(x, DROP_SHARE, np.random.default_rng(0))
    gone = x.valid & ~dropped.valid
    assert gone.sum() == round(DROP_SHARE * x.valid.sum()) and not (dropped.valid & ~x.valid).any()
    assert x.valid.sum() == np.isfinite(depth).sum()  # the input is not changed
    again = drop_pixels(x, DROP_SHARE, np.random.default_rng(0))
    assert np.array_equal(again.valid, dropped.valid)  # a fixed generator: the same draw


def test_agreement_counts_equal_painted_pixels_and_their_miou():
    base = np.zeros((4, 4), np.uint8)
    base[:, 2:] = 1
    other = base.copy()
    other[0, 0] = 1  # one of 16 pixels differs
    a = agreement(other, base)
    assert a["equal"] == 15 / 16
    assert np.isclose(a["miou"], np.mean([7 / 8, 8 / 9]))
    assert agreement(base, base) == {"equal": 1.0, "miou": 1.0}


def test_stability_of_a_deterministic_road_is_total_under_a_rename_and_near_total_under_a_drop():
    depth = flat_road()
    x = LabelInput(depth, np.isfinite(depth), None, CALIB)
    config = LabelConfig(num_levels=3, disparity_tolerance=0.1, min_inliers=50)
    out = stability(x, LabelInput(depth.copy(), x.valid.copy(), None, CALIB), config, drops=3)
    assert out["renamed"] == {"equal": 1.0, "miou": 1.0}
    assert len(out["drops"]) == 3 and out["worst_drop"]["equal"] >= 0.99
    assert out["worst_drop"]["equal"] == min(d["equal"] for d in out["drops"])
    half = x.valid.copy()
    half[:, : CALIB.width // 2] = False  # a frame that is not the same: no depth on its left half
    assert stability(x, LabelInput(depth, half, None, CALIB), config, drops=0)["renamed"]["equal"] < 0.9
