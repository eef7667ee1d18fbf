"""Segmenter, road fit and frame geometry on hand-made depth, and the real KITTI 2015 frame."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.errors import LabelConfigError
from labels.geometry import plan_geometry
from labels.road import PRIOR, SURFACE, surface_from_plane
from labels.road_fit import fit_road
from labels.quadtree import CLOSE, FAR, GROUND, IGNORE, MIDDLE
from labels.segment import SegmentError, segment, segment_depth
from tests._labels_helpers import CAMERA_HEIGHT, road_scene

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "kitti2015-huyaoyu-Tutorial2020_Stereo"
CONFIG = LabelConfig(disparity_tolerance=0.1)
LEVEL = surface_from_plane(CONFIG, CAMERA_HEIGHT, 0.0, 0.0, PRIOR, 0)  # a level road under the camera


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


@pytest.mark.parametrize("pitch", [0.0, 2.0])
def test_road_fit_recovers_the_rig(pitch):
    depth, road, calib = road_scene(3, 640, 192, pitch_deg=pitch)
    valid = np.isfinite(depth)
    fit = fit_road(np.where(valid, depth, 0), valid, calib, CONFIG)
    assert fit.source == SURFACE
    assert fit.camera_height == pytest.approx(CAMERA_HEIGHT, abs=0.01)
    assert fit.tilt_deg == pytest.approx(pitch, abs=0.1)


def test_segment_on_an_analytic_scene():
    depth, road, calib = road_scene(1, 640, 192)
    valid = np.isfinite(depth)
    label, fit = segment_depth(np.where(valid, depth, 0), valid, calib, CONFIG)
    assert iou(label == GROUND, road) >= 0.97
    assert (label[~valid] == IGNORE).all()
    obstacle = valid & ~road
    truth = np.digitize(depth, [10, 20], right=True) + 1
    assert iou((label == CLOSE) & obstacle, (truth == CLOSE) & obstacle) >= 0.9


def test_distance_bins_z_and_range():
    calib = Calibration(100.0, 100.0, 15.5, 7.5, 0.5, 32, 16)
    depth = np.full((16, 32), 9.9, np.float32)
    depth[:, :8] = 15.0
    depth[:, 8:16] = 25.0
    depth[0, 0] = np.inf  # valid but too far to resolve: far
    valid = np.ones((16, 32), bool)
    valid[1, 1] = False
    far_plane = surface_from_plane(CONFIG, 100.0, 0.0, 0.0, PRIOR, 0)  # no pixel is near this road: no ground
    label = segment(depth, valid, calib, far_plane, CONFIG)
    assert label[0, 0] == FAR and label[1, 1] == IGNORE
    assert (label[2:, :8] == MIDDLE).all() and (label[:, 8:16] == FAR).all() and (label[:, 16:] == CLOSE).all()
    # Range is longer than Z off-axis: the corner column at 9.9 m Z is beyond 10 m of range.
    ranged = segment(depth, valid, calib, far_plane, LabelConfig(distance="range"))
    assert ranged[0, 31] == MIDDLE and ranged[8, 16] == CLOSE


def test_segment_refuses_mismatched_inputs():
    calib = Calibration(100.0, 100.0, 15.5, 7.5, 0.5, 32, 16)
    with pytest.raises(SegmentError, match="calibration is for 32x16"):
        segment(np.ones((16, 16), np.float32), np.ones((16, 16), bool), calib, LEVEL, CONFIG)


@pytest.mark.parametrize("bad, match", [(dict(close_max=30.0), "close_max"),
                                        (dict(resize=(1000, 352)), "resize 1000x352")])
def test_config_validation(bad, match):
    with pytest.raises(LabelConfigError, match=match):
        LabelConfig(**bad)


def test_config_round_trip():
    cfg = LabelConfig(resize=(640, 192))
    assert LabelConfig.from_dict(cfg.to_dict()) == cfg


def test_kitti_crop_geometry():
    geom = plan_geometry(1242, 375, 6)
    assert geom.crop == (13, 23, 1216, 352)
    calib = Calibration(721.5377, 721.5377, 609.5593, 172.854, 0.5327, 1242, 375)
    cropped = geom.calib(calib)
    assert (cropped.cx, cropped.cy, cropped.width, cropped.height) == pytest.approx((596.5593, 149.854, 1216, 352))
    image = np.arange(375 * 1242 * 3, dtype=np.int64).reshape(375, 1242, 3).astype(np.uint8)
    np.testing.assert_array_equal(geom.image(image), image[23:, 13:1229])
    resized = plan_geometry(1242, 375, 6, resize=(640, 192))
    assert resized.image(image).shape == (192, 640, 3) and resized.crop == (0, 0, 1242, 375)
    assert resized.per_pixel(np.ones((375, 1242), bool)).dtype == bool


@pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata (KITTI 2015 sample) is not beside the repo")
def test_real_kitti_frame_camera_height():
    gt = cv2.imread(str(REALDATA / "training/disp_occ_0/000005_10.png"), cv2.IMREAD_UNCHANGED)
    disparity = gt.astype(np.float32) / 256.0
    calib = Calibration(721.5377, 721.5377, 609.5593, 172.854, 0.5327, 1242, 375)
    valid = disparity > 0
    depth = np.where(valid, calib.fx * calib.baseline / np.maximum(disparity, 1e-6), 0).astype(np.float32)
    geom = plan_geometry(1242, 375, 6)
    label, fit = segment_depth(geom.per_pixel(depth), geom.per_pixel(valid), geom.calib(calib), CONFIG)
    assert fit.source == SURFACE
    assert abs(fit.camera_height - 1.64) <= 0.05, fit.camera_height
    assert fit.tilt_deg < 3
    assert (label == GROUND).sum() > 20000  # the road in front is labelled ground


def _wall_on_the_road(width: int = 64, height: int = 200, wall_z: float = 8.0):
    """Flat road (camera CAMERA_HEIGHT above it, no tilt) and a vertical wall at wall_z standing on it:
    (depth, height above the road, road mask, calib)."""
    calib = Calibration(400.0, 400.0, width / 2 - 0.5, 10.0, 0.54, width, height)
    v = (np.arange(height, dtype=np.float32) - calib.cy) / calib.fy
    road_z = np.where(v > 0, CAMERA_HEIGHT / np.maximum(v, 1e-6), np.inf)
    z = np.minimum(road_z, wall_z)[:, None].repeat(width, 1).astype(np.float32)
    road = (road_z < wall_z)[:, None].repeat(width, 1)
    above = CAMERA_HEIGHT - z * v[:, None]
    return z, above, road, calib


def test_the_bottom_of_a_wall_is_not_ground_with_exact_depth():
    depth, above, road, calib = _wall_on_the_road()
    valid = np.isfinite(depth)
    plane = LEVEL
    bottom = ~road & valid & (above <= CONFIG.ground_tolerance)  # within the band, yet on the wall
    assert bottom.sum() >= 2 * depth.shape[1]  # the case exists: rows of wall inside the band
    label = segment(depth, valid, calib, plane, CONFIG)
    assert not (label[bottom] == GROUND).any()
    # the road keeps its label, but for the one row whose neighbour above is the wall's foot
    contact = road & np.roll(~road, 1, axis=0)
    assert (label[road & ~contact] == GROUND).all()
    # with a stereo-size disparity tolerance a pixel's height error exceeds a wall's step per row:
    # the wall test is off (only the raised blocks of labels.road_band see the wall's foot), and
    # the road clear of the wall's blocks keeps its label
    stereo = segment(depth, valid, calib, plane, LabelConfig(disparity_tolerance=1.0))
    rows = np.arange(depth.shape[0])[:, None]
    contact_row = int(np.flatnonzero(road[:, 0])[0])
    assert (stereo[road & (rows >= contact_row + 16)] == GROUND).all()


def test_a_noisy_road_does_not_trip_the_wall_test():
    depth, above, road, calib = _wall_on_the_road()
    rng = np.random.default_rng(0)
    noisy = (depth * (1 + 0.012 * rng.standard_normal(depth.shape))).astype(np.float32)  # ~2 cm in height
    valid = np.isfinite(noisy)
    plane = LEVEL
    label = segment(noisy, valid, calib, plane, CONFIG)
    v = (np.arange(depth.shape[0]) - calib.cy) / calib.fy
    in_band = road & (np.abs(CAMERA_HEIGHT - noisy * v[:, None]) <= CONFIG.ground_tolerance)
    # clear of the 16-px blocks at the wall's foot, whose median height the wall lifts (labels.road_band)
    rows = np.arange(depth.shape[0])[:, None]
    in_band &= rows >= int(np.flatnonzero(road[:, 0])[0]) + 16
    assert in_band.sum() > 1000 and (label[in_band] == GROUND).all()
