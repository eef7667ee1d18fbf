"""Per-pixel disparity uncertainty in the segmenter: ambiguous pixels become ignore, nothing else moves."""

from __future__ import annotations

import numpy as np
import pytest

from labels.config import LabelConfig
from labels.ground import fit_ground, ground_band, height_rate, height_slope
from labels.quadtree import CLOSE, FAR, GROUND, IGNORE, MIDDLE
from labels.segment import segment, segment_depth
from labels.uncertain import ambiguous
from labels.calibration import Calibration
from tests._labels_helpers import CAMERA_HEIGHT, road_scene

STEREO = LabelConfig(disparity_tolerance=1.0)
NO_GROUND = np.array([0.0, 1.0, 0.0, -100.0])  # a plane no pixel is near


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
    plain, fit = segment_depth(z, valid, calib, STEREO, seed=0)
    zero, fit0 = segment_depth(z, valid, calib, STEREO, seed=0, uncertainty=np.zeros(z.shape, np.float32))
    np.testing.assert_array_equal(plain, zero)
    np.testing.assert_array_equal(fit.plane, fit0.plane)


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
    plane = fit_ground(z, valid, calib, STEREO, 0).plane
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


def test_ambiguous_is_exact_against_a_dense_sweep():
    # Compare the three-point test with the label at 41 disparities across each pixel's interval.
    depth, road, calib = road_scene(5, 160, 48)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0).astype(np.float32)
    plane = fit_ground(z, valid, calib, STEREO, 0).plane
    rng = np.random.default_rng(0)
    sig = rng.uniform(0.0, 3.0, z.shape).astype(np.float32)
    fb = calib.fx * calib.baseline
    d = np.where(valid, fb / np.where(valid, z, 1), 0)
    labels = []
    for t in np.linspace(-1, 1, 41):
        dt = d + t * sig
        zt = np.where(valid & (dt > 0), fb / np.where(dt > 0, dt, 1), np.inf).astype(np.float32)
        labels.append(segment(zt, valid, calib, plane, STEREO))
    swept = np.any(np.stack(labels) != labels[20], axis=0)
    exact = ambiguous(z, valid & np.isfinite(z), sig, calib, plane, STEREO)
    assert not (swept & ~exact).any()  # every pixel the sweep sees change is caught
    # and the exact test flags only a thin extra margin the sweep's grid steps over
    assert (exact & ~swept).sum() <= 0.01 * valid.sum()


def test_plane_is_fitted_on_precise_pixels_only():
    depth, road, calib = road_scene(3, 320, 96)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0).astype(np.float32)
    truth = fit_ground(z, valid, calib, STEREO, 0)
    # Corrupt the lower-left quarter badly and mark it uncertain: the fit must ignore it.
    bad = np.zeros(z.shape, bool)
    bad[60:, :160] = True
    noisy = np.where(bad & valid, z * 0.8, z).astype(np.float32)
    sig = np.where(bad, np.float32(5.0), np.float32(0.0))
    _, fit = segment_depth(noisy, valid, calib, STEREO, seed=0, uncertainty=sig)
    assert fit.camera_height == pytest.approx(truth.camera_height, abs=0.02)
    _, pulled = segment_depth(noisy, valid, calib, STEREO, seed=0)
    assert abs(pulled.camera_height - truth.camera_height) > abs(fit.camera_height - truth.camera_height)


def test_shape_mismatch_is_refused():
    depth, valid, sig, calib = _flat([5.0, 6.0], 1.0)
    with pytest.raises(ValueError, match="uncertainty"):
        ambiguous(depth, valid, sig[:, :1], calib, NO_GROUND, STEREO)



def test_segment_ground_is_the_shared_band():
    """labels.ground.ground_band is the band segment and ambiguous both test: with stereo
    precision (no wall test) segment's ground is exactly that band on the valid pixels."""
    depth, road, calib = road_scene(4, 320, 96)
    valid = np.isfinite(depth)
    z = np.where(valid, depth, 0).astype(np.float32)
    plane = np.array([0.0, 1.0, 0.0, -CAMERA_HEIGHT])
    rate, offset = height_rate(calib, plane)
    band = ground_band(z, rate, offset, height_slope(calib, STEREO), STEREO) & valid
    assert band.any() and np.array_equal(segment(z, valid, calib, plane, STEREO) == GROUND, band)
