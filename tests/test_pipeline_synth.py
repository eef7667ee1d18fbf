"""Synthetic KITTI-format scenes: geometry and photometry of the truth, determinism, CLI."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pipeline.inputs.kitti import scan, load_frame
from pipeline.inputs.manifest import read_manifest
from pipeline.synth import SEM_OBSTACLE, SEM_ROAD, SEM_SKY, SynthConfig, load_truth, write_synth

from _foundation_helpers import file_bytes, run_cli


def _render(tmp_path_factory, layout: str, frames: int, seed: int):
    root = tmp_path_factory.mktemp("synth") / layout
    result = run_cli("synth", root, "--frames", frames, "--layout", layout, "--size", "480x144", "--seed", seed)
    assert result.exit_code == 0, result.output
    return root


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory):
    return _render(tmp_path_factory, "raw", frames=4, seed=3)


@pytest.fixture(scope="module")
def root2015(tmp_path_factory):
    return _render(tmp_path_factory, "stereo2015", frames=3, seed=5)


def _warp_error(frame, disparity: np.ndarray, valid: np.ndarray) -> float:
    """Mean absolute grey-level difference between left and the right view warped by `disparity`."""
    left = cv2.cvtColor(frame.left, cv2.COLOR_RGB2GRAY).astype(np.float32)
    right = cv2.cvtColor(frame.right, cv2.COLOR_RGB2GRAY).astype(np.float32)
    h, w = left.shape
    xs = np.tile(np.arange(w, dtype=np.float32), (h, 1)) - disparity.astype(np.float32)
    ys = np.tile(np.arange(h, dtype=np.float32)[:, None], (1, w))
    warped = cv2.remap(right, xs, ys, cv2.INTER_LINEAR)
    keep = valid & (xs >= 0)
    return float(np.abs(warped - left)[keep].mean())


@pytest.mark.parametrize("which", ["raw", "stereo2015"])
def test_warp_by_gt_disparity_reproduces_left(which, raw_root, root2015):
    root = raw_root if which == "raw" else root2015
    records, skipped = scan(root)
    assert skipped == [] and len(records) >= 3
    rng = np.random.default_rng(0)
    for rec in records:
        frame = load_frame(root, rec)
        gt = frame.gt_disparity
        valid = gt > 0
        assert valid.mean() > 0.5
        err_gt = _warp_error(frame, gt, valid)
        err_zero = _warp_error(frame, np.zeros_like(gt), valid)
        err_random = _warp_error(frame, rng.uniform(0, gt.max(), gt.shape), valid)
        assert err_gt < 0.35 * min(err_zero, err_random), (rec.frame_id, err_gt, err_zero, err_random)


def test_road_lies_camera_height_below_a_level_camera(tmp_path):
    config = SynthConfig(frames=2, layout="stereo2015", width=480, height=144, seed=11,
                         pitch_std_deg=0, roll_std_deg=0, yaw_std_deg=0)
    write_synth(tmp_path / "k", config, progress=False)
    for rec in scan(tmp_path / "k")[0]:
        calib = load_frame(tmp_path / "k", rec).calib
        depth, semantic = load_truth(tmp_path / "k", rec.frame_id)
        v = np.arange(depth.shape[0], dtype=np.float64)[:, None].repeat(depth.shape[1], 1)
        road = (semantic == SEM_ROAD) & (depth < 60)
        assert road.sum() > 1000
        below = (v[road] - calib.cy) * depth[road] / calib.fy  # camera y points down
        assert np.all(np.abs(below - 1.65) < 0.02), (below.min(), below.max())


def test_pitched_camera_breaks_the_level_assumption(tmp_path):
    """The height test above can fail: with pitch the same back-projection drifts with distance."""
    config = SynthConfig(frames=1, layout="stereo2015", width=480, height=144, seed=11, pitch_std_deg=1.5)
    write_synth(tmp_path / "k", config, progress=False)
    rec = scan(tmp_path / "k")[0][0]
    calib = load_frame(tmp_path / "k", rec).calib
    depth, semantic = load_truth(tmp_path / "k", rec.frame_id)
    v = np.arange(depth.shape[0], dtype=np.float64)[:, None].repeat(depth.shape[1], 1)
    road = (semantic == SEM_ROAD) & (depth < 60)
    below = (v[road] - calib.cy) * depth[road] / calib.fy
    assert np.abs(below - 1.65).max() > 0.02


def test_truth_matches_disparity_and_classes(root2015):
    for rec in scan(root2015)[0]:
        frame = load_frame(root2015, rec)
        depth, semantic = load_truth(root2015, rec.frame_id)
        assert depth.dtype == np.float32 and semantic.dtype == np.uint8 and depth.shape == frame.left.shape[:2]
        assert set(np.unique(semantic)) == {SEM_ROAD, SEM_OBSTACLE, SEM_SKY}
        assert np.all(np.isinf(depth[semantic == SEM_SKY])) and np.all(frame.gt_disparity[semantic == SEM_SKY] == 0)
        near = (frame.gt_disparity > 0) & (depth < 80)
        from_disp = frame.calib.fx * frame.calib.baseline / frame.gt_disparity[near]
        np.testing.assert_allclose(from_disp, depth[near], rtol=2e-3)
        noc = cv2.imread(str(root2015 / rec.gt.replace("disp_occ_0", "disp_noc_0")), cv2.IMREAD_UNCHANGED)
        occ = cv2.imread(str(root2015 / rec.gt), cv2.IMREAD_UNCHANGED)
        assert np.all((noc > 0) <= (occ > 0)) and (noc > 0).sum() < (occ > 0).sum()


def test_obstacles_span_near_and_far(raw_root):
    depths = np.concatenate([load_truth(raw_root, r.frame_id)[0][load_truth(raw_root, r.frame_id)[1] == SEM_OBSTACLE]
                             for r in scan(raw_root)[0]])
    assert depths.min() < 8 and depths.max() > 40


def test_same_seed_same_bytes_other_seed_differs(tmp_path):
    args = ["--frames", 2, "--layout", "raw", "--size", "160x64", "--drives", 2]
    for name, seed in (("a", 7), ("b", 7), ("c", 8)):
        assert run_cli("synth", tmp_path / name, *args, "--seed", seed).exit_code == 0
    a, b, c = (file_bytes(tmp_path / n) for n in "abc")
    assert a == b
    assert a.keys() == c.keys() and any(a[k] != c[k] for k in a if k.endswith(".png"))


def test_rig_calibration_scales_with_size(tmp_path):
    for size, width in (("1242x375", 1242), ("620x188", 620)):
        root, out = tmp_path / size, tmp_path / f"{size}.csv"
        assert run_cli("synth", root, "--frames", 1, "--size", size, "--drives", 1).exit_code == 0
        assert run_cli("manifest", root, "-o", out).exit_code == 0
        rows = read_manifest(out).rows
        np.testing.assert_allclose(rows["fx"], 721.5377 * width / 1242, rtol=1e-9)
        np.testing.assert_allclose(rows["baseline"], 0.5327, atol=1e-9)
        assert (rows["width"] == width).all()


def test_synth_refuses_a_bad_size(tmp_path):
    bad = run_cli("synth", tmp_path / "x", "--size", "640by192")
    assert bad.exit_code != 0 and "640by192" in bad.output and len(bad.output.strip().splitlines()) == 1


def test_synth_refuses_zero_frames(tmp_path):
    assert run_cli("synth", tmp_path / "y", "--frames", 0).exit_code != 0


def test_synth_refuses_a_folder_that_is_not_empty_unless_overwrite(tmp_path):
    (tmp_path / "z").mkdir()
    (tmp_path / "z" / "keep.txt").write_text("mine")
    busy = run_cli("synth", tmp_path / "z", "--frames", 1, "--size", "64x32")
    assert busy.exit_code != 0 and "not empty" in busy.output
    assert (tmp_path / "z" / "keep.txt").read_text() == "mine"
    assert run_cli("synth", tmp_path / "z", "--frames", 1, "--size", "64x32", "--overwrite").exit_code == 0
    assert not (tmp_path / "z" / "keep.txt").exists()


def test_load_truth_names_the_missing_file(raw_root):
    from labels.errors import FrameError

    with pytest.raises(FrameError, match=r"gt/depth/no_such_frame\.npy"):
        load_truth(raw_root, "no_such_frame")
