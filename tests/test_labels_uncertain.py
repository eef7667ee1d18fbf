"""Per-pixel disparity uncertainty in the segmenter: ambiguous pixels become ignore, nothing else moves."""

from __future__ import annotations

import numpy as np
import pytest

from labels.config import LabelConfig
from labels.road import PRIOR, surface_from_plane
from labels.road_fit import fit_road
from labels.quadtree import CLOSE, FAR, GROUND, IGNORE, MIDDLE
from labels.segment import segment, segment_depth
from labels.uncertain import ambiguous
from labels.road import height_slope
from labels.road_band import raised_blocks, road_classes
from labels.calibration import Calibration
from tests._labels_helpers import CAMERA_HEIGHT, road_scene

STEREO = LabelConfig(disparity_tolerance=1.0)
NO_GROUND = surface_from_plane(STEREO, 100.0, 0.0, 0.0, PRIOR, 0)  # a road no pixel is near


def _flat(depths: list[float], sigma: float | list[float]):
    """One row of pixels at the given depths [m] on the optical axis: (depth, valid, sigma, calib)."""
    n = len(depths)
    calib = Calibration(100.0, 100.0, (n - 1) / 2, 0.0, 0.5, n, 1)  # fB = 50 px m
    depth = np.array([depths], np.float32)
    sig = np.broadcast_to(np.asarray(sigma, np.float32), depth.shape).copy()
    return depth, np.ones(depth.shape, bool), sig, calib


def test_no_or_zero_uncertainty_changes_nothing():
    depth, road, calib = road_scene(2, 320, 96)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0)
    plain, fit = segment_depth(z, valid, calib, STEREO)
    zero, fit0 = segment_depth(z, valid, calib, STEREO, uncertainty=np.zeros(z.shape, np.float32))
    np.testing.assert_array_equal(plain, zero)
    np.testing.assert_array_equal(fit.coefficients(), fit0.coefficients())


def test_distance_class_that_changes_within_sigma_is_ignored():
    # fB = 50 px m: 19 m is d = 2.63 px, 21 m is 2.38 px; with sigma 0.2 px the 19 m pixel spans
    # 17.7..20.5 m (middle and far), the 5 m pixel (d = 10) stays close, 40 m (1.25 px) stays far.
    depth, valid, sig, calib = _flat([5.0, 19.0, 40.0], 0.2)
    label = segment(depth, valid, calib, NO_GROUND, STEREO, uncertainty=sig)
    assert label.tolist() == [[CLOSE, IGNORE, FAR]]
    assert segment(depth, valid, calib, NO_GROUND, STEREO).tolist() == [[CLOSE, MIDDLE, FAR]]


def test_infinite_sigma_is_ignore_and_zero_sigma_is_kept():
    depth, valid, sig, calib = _flat([5.0, 5.0, 40.0], [np.inf, 0.0, np.inf])
    label = segment(depth, valid, calib, NO_GROUND, STEREO, uncertainty=sig)
    assert label.tolist() == [[IGNORE, CLOSE, IGNORE]]


def test_road_pixels_near_the_band_edge_are_ignored_and_clear_ones_kept():
    depth, road, calib = road_scene(4, 320, 96)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0)
    plane = fit_road(z, valid, calib, STEREO)
    exact = segment(z, valid, calib, plane, STEREO)
    fb = calib.fx * calib.baseline
    # Push the road's disparity 1.5 px too near: outside the 1 px band, an obstacle without sigma.
    d = np.where(road, fb / np.where(road, z, 1) + 1.5, fb / np.maximum(z, 1e-6))
    shifted = np.where(valid, fb / d, 0).astype(np.float32)
    sig = np.full(z.shape, 2.0, np.float32)
    guessed = segment(shifted, valid, calib, plane, STEREO)
    unsure = segment(shifted, valid, calib, plane, STEREO, uncertainty=sig)
    near_road = road & (z < 15)
    assert (guessed[near_road] != GROUND).mean() > 0.5  # without sigma these became obstacles
    assert (unsure[near_road] == IGNORE).mean() > 0.9  # with it they are neither ground nor obstacle
    # Ignoring never invents a class: every labelled pixel keeps the label it had without sigma.
    kept = unsure != IGNORE
    np.testing.assert_array_equal(unsure[kept], guessed[kept])
    assert (exact[road & (z < 15)] == GROUND).mean() > 0.95


def test_ambiguous_matches_a_dense_sweep(monkeypatch):
    # The SAMPLES-point test against the same test at 41 disparities across each pixel's interval
    # (raised blocks held fixed in both, as `segment` holds them).
    import labels.uncertain as uncertain

    depth, road, calib = road_scene(5, 160, 48)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0).astype(np.float32)
    surface = fit_road(z, valid, calib, STEREO)
    rng = np.random.default_rng(0)
    sig = rng.uniform(0.0, 3.0, z.shape).astype(np.float32)
    finite = valid & np.isfinite(z)
    sampled = ambiguous(z, finite, sig, calib, surface, STEREO)
    monkeypatch.setattr(uncertain, "SAMPLES", 41)  # linspace(-1, 1, 9) is a subset of linspace(-1, 1, 41)
    swept = ambiguous(z, finite, sig, calib, surface, STEREO)
    assert sampled.sum() > 100 and not (sampled & ~swept).any()  # every pixel flagged changes class
    assert (swept & ~sampled).sum() <= 0.01 * valid.sum()  # the 9 samples miss only thin margins


def test_road_is_fitted_on_precise_pixels_only():
    depth, road, calib = road_scene(3, 320, 96)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0).astype(np.float32)
    truth = fit_road(z, valid, calib, STEREO)
    # Corrupt the lower-left quarter badly and mark it uncertain: the fit must not see it.
    bad = np.zeros(z.shape, bool)
    bad[60:, :160] = True
    noisy = np.where(bad & valid, z * 0.8, z).astype(np.float32)
    sig = np.where(bad, np.float32(5.0), np.float32(0.0))
    _, fit = segment_depth(noisy, valid, calib, STEREO, uncertainty=sig)
    assert fit.camera_height == pytest.approx(truth.camera_height, abs=0.02)
    precise = fit_road(noisy, valid & (sig <= STEREO.disparity_tolerance), calib, STEREO)
    everything = fit_road(noisy, valid, calib, STEREO)
    assert np.array_equal(fit.coefficients(), precise.coefficients())
    assert not np.array_equal(fit.coefficients(), everything.coefficients())


def test_shape_mismatch_is_refused():
    depth, valid, sig, calib = _flat([5.0, 6.0], 1.0)
    with pytest.raises(ValueError, match="uncertainty"):
        ambiguous(depth, valid, sig[:, :1], calib, NO_GROUND, STEREO)



def test_segment_ground_is_the_shared_band():
    """labels.road_band.road_classes is the rule segment and ambiguous both apply: with stereo
    precision (no wall test) and no raised block, segment's ground is exactly its ground."""
    depth, road, calib = road_scene(4, 320, 96)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0).astype(np.float32)
    level = surface_from_plane(STEREO, CAMERA_HEIGHT, 0.0, 0.0, PRIOR, 0)
    s = level.signed_height(z, calib)
    assert not raised_blocks(s, valid, STEREO).any()
    ground, _ = road_classes(s, z, height_slope(calib, STEREO), STEREO)
    assert ground.any() and np.array_equal(segment(z, valid, calib, level, STEREO) == GROUND, ground & valid)
