"""Each KITTI layout read back, and the real KITTI 2015 frame's calibration."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.inputs.kitti import detect_layout, load_frame, scan
from pipeline.inputs.manifest import build_manifest

from _foundation_helpers import KITTI2015_REAL, make_root, to_object, to_stereo2012


@pytest.fixture(scope="module")
def roots(tmp_path_factory):
    base = tmp_path_factory.mktemp("layouts")
    s2015 = make_root(base / "stereo2015", "stereo2015", frames=3, seed=1)
    return {
        "raw": make_root(base / "raw", "raw", frames=5, seed=1, drives=2),
        "stereo2015": s2015,
        "stereo2012": to_stereo2012(s2015, base / "stereo2012"),
        "object": to_object(s2015, base / "object"),
    }


@pytest.mark.parametrize("layout", ["raw", "stereo2015", "stereo2012", "object"])
def test_layout_read_back(layout, roots):
    root = roots[layout]
    assert detect_layout(root) == layout
    records, skipped = scan(root)
    assert skipped == []
    assert len(records) == (5 if layout == "raw" else 3)
    prefix = {"raw": "2011_09_26_drive_000", "stereo2015": "stereo2015_training_0000",
              "stereo2012": "stereo2012_training_0000", "object": "object_training_0000"}[layout]
    assert all(r.frame_id.startswith(prefix) for r in records)
    for rec in records:
        frame = load_frame(root, rec)
        assert frame.left.shape == (96, 320, 3) and frame.left.dtype == np.uint8
        assert frame.layout == layout and frame.frame_id == rec.frame_id
        assert frame.calib.fx == pytest.approx(721.5377 * 320 / 1242, rel=1e-9)
        assert frame.calib.baseline == pytest.approx(0.5327, abs=1e-9)
        assert (frame.gt_disparity is None) == (layout == "object")
        if layout == "raw":
            assert frame.drive == frame.frame_id[:26] and frame.date == "2011_09_26"
        else:
            assert frame.drive == frame.frame_id  # no drives: frame-disjoint splits


def test_gt_is_the_same_disparity_in_every_layout(roots):
    """raw stores depth, stereo 2015/2012 disparity: both read back as the same disparity map."""
    a = load_frame(roots["stereo2015"], scan(roots["stereo2015"])[0][0])
    b = load_frame(roots["stereo2012"], scan(roots["stereo2012"])[0][0])
    np.testing.assert_array_equal(a.gt_disparity, b.gt_disparity)
    np.testing.assert_array_equal(a.left, b.left)


def test_raw_frames_spread_over_drives(roots):
    drives = {r.drive for r in scan(roots["raw"])[0]}
    assert drives == {"2011_09_26_drive_0001_sync", "2011_09_26_drive_0002_sync"}


real = pytest.mark.skipif(not KITTI2015_REAL.is_dir(), reason=f"real KITTI sample not found at {KITTI2015_REAL}")


@real
def test_real_kitti2015_calibration():
    assert detect_layout(KITTI2015_REAL) == "stereo2015"
    records, skipped = scan(KITTI2015_REAL)
    assert skipped == [] and [r.frame_id for r in records] == ["stereo2015_training_000005"]
    frame = load_frame(KITTI2015_REAL, records[0])
    assert frame.calib.fx == pytest.approx(721.5377, abs=1e-4)
    assert frame.calib.baseline == pytest.approx(0.5327, abs=1e-4)
    assert (frame.calib.width, frame.calib.height) == (1242, 375)
    gt = frame.gt_disparity
    assert gt.dtype == np.float32 and 0.15 < (gt > 0).mean() < 0.25 and 100 < gt.max() < 102


@real
def test_real_kitti2015_manifest():
    manifest = build_manifest(KITTI2015_REAL)
    assert len(manifest) == 1 and manifest.skipped == []
    row = manifest.rows.iloc[0]
    assert row["gt"] == "training/disp_occ_0/000005_10.png" and bool(row["has_gt"])
    assert manifest.load_frame(0).left.shape == (375, 1242, 3)
