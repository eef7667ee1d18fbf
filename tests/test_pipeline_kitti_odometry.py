"""The KITTI odometry layout: detection from three roots, frame ids, calibration, splits by sequence,
a bad calib.txt skipping only its sequence, and the CLI stages (manifest, labels, stereonet train)."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.inputs.kitti import LayoutError, detect_layout, load_frame, scan
from pipeline.inputs.manifest import ManifestConfig, build_manifest, read_manifest
from pipeline.shards.store import read_index

from _foundation_helpers import ODOMETRY_REAL, make_root, run_cli, to_odometry


@pytest.fixture(scope="module")
def s2015(tmp_path_factory):
    return make_root(tmp_path_factory.mktemp("odo") / "s2015", "stereo2015", frames=3, seed=2)


@pytest.fixture(scope="module")
def odo(s2015, tmp_path_factory):
    """Three sequences 00, 01, 07 of 3 frames each under dataset/sequences/."""
    return to_odometry(s2015, tmp_path_factory.mktemp("odo") / "kitti", ("00", "01", "07"))


@pytest.mark.parametrize("sub", ["", "dataset", "dataset/sequences"])
def test_every_root_spelling_reads_the_same_frames(odo, sub):
    root = odo / sub if sub else odo
    assert detect_layout(root) == "odometry"
    records, skipped = scan(root)
    assert skipped == []
    assert [r.frame_id for r in records][:4] == ["odometry_00_000000", "odometry_00_000001",
                                                 "odometry_00_000002", "odometry_01_000000"]
    assert len(records) == 9 and {r.drive for r in records} == {"00", "01", "07"}
    rec = records[0]
    prefix = {"": "dataset/sequences/", "dataset": "sequences/", "dataset/sequences": ""}[sub]
    assert rec.left == f"{prefix}00/image_2/000000.png" and rec.right == f"{prefix}00/image_3/000000.png"
    assert rec.calib.endswith("00/calib.txt") and rec.gt == "" and rec.subset == "" and rec.date == ""
    frame = load_frame(root, rec)
    assert frame.left.shape == (96, 320, 3) and frame.gt_disparity is None
    assert frame.calib.fx == pytest.approx(721.5377 * 320 / 1242, rel=1e-9)
    assert frame.calib.baseline == pytest.approx(0.5327, abs=1e-9)
    assert frame.drive == "00" and frame.frame == "000000" and frame.layout == "odometry"


def test_the_images_are_read_as_written(s2015, odo):
    rec = scan(odo)[0][4]  # sequence 01, frame 1 <- stereo 2015 frame 000001
    frame = load_frame(odo, rec)
    src = load_frame(s2015, scan(s2015)[0][1])
    np.testing.assert_array_equal(frame.left, src.left)
    np.testing.assert_array_equal(frame.right, src.right)


def test_splits_keep_each_sequence_whole(odo):
    manifest = build_manifest(odo, ManifestConfig(val_ratio=0.34, test_ratio=0.33))
    by_seq = manifest.rows.groupby("drive")["split"].nunique()
    assert (by_seq == 1).all() and set(manifest.rows["split"]) == {"train", "val", "test"}


def test_monodepth2_split_file_names_the_sequence_as_an_integer(odo, tmp_path):
    split = tmp_path / "test_files.txt"
    split.write_text("7 2 l\n07 1 r\n1 0 l\n")
    manifest = build_manifest(odo, ManifestConfig(split_files=(("test", str(split)),)))
    assert manifest.frame_ids == ["odometry_07_000002", "odometry_07_000001_r", "odometry_01_000000"]
    assert manifest.skipped == []


@pytest.mark.parametrize("calib_text, cause", [
    ("P0: 1 0 0 0 0 1 0 0 0 0 1 0\nP1: 1 0 0 -1 0 1 0 0 0 0 1 0\n", "missing calibration key P2"),
    ("P2 7 0 0\n", "malformed calibration line"),
    (None, "calibration file not found"),
])
def test_a_bad_calib_skips_only_its_sequence(s2015, tmp_path, calib_text, cause):
    root = to_odometry(s2015, tmp_path / "kitti", ("00", "01"))
    calib = root / "dataset/sequences/01/calib.txt"
    if calib_text is None:
        calib.unlink()
    else:
        calib.write_text(calib_text)
    records, skipped = scan(root)
    assert {r.drive for r in records} == {"00"} and len(records) == 3
    assert len(skipped) == 1
    path, reason = skipped[0]
    assert path == "dataset/sequences/01/calib.txt"
    assert cause in reason and str(calib) in reason and "sequence 01 (3 frames) skipped" in reason


def test_a_sequence_folder_as_root_says_which_folder_to_pass(odo):
    with pytest.raises(LayoutError, match="one odometry sequence folder; pass its parent"):
        detect_layout(odo / "dataset/sequences/00")


def test_manifest_labels_and_stereonet_train_through_the_cli(s2015, tmp_path):
    root = to_odometry(s2015, tmp_path / "kitti", ("04", "05"))
    (root / "dataset/sequences/05/calib.txt").write_text("P2: 1 2 3\n")
    res = run_cli("manifest", root, "--output", tmp_path / "m.csv")
    assert res.exit_code == 0, res.output
    manifest = read_manifest(tmp_path / "m.csv")
    assert manifest.meta["layout"] == "odometry" and len(manifest) == 3
    assert "05/calib.txt" in manifest.skipped[0][0]
    # the skipped sequence is one failure of the run (named), the other sequence is labelled
    res = run_cli("labels", tmp_path / "m.csv", "--out", tmp_path / "shards", "--depth", "sgbm", "--no-progress",
                  "--allow-failures", "1")
    assert res.exit_code == 0, res.output
    assert "1 frames failed" in res.output and "sequence 05 (3 frames) skipped" in res.output
    index = read_index(tmp_path / "shards")
    assert index["num_frames"] == 3
    res = run_cli("stereonet", "train", tmp_path / "m.csv", "--out", tmp_path / "run", "--steps", "1",
                  "--minutes", "0", "--batch-size", "1", "--crop", "64x32", "--split", "all", "--no-progress")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run" / "stereonet.pt").is_file()


real = pytest.mark.skipif(not ODOMETRY_REAL.is_dir(), reason=f"real odometry sample not found at {ODOMETRY_REAL}")


@real
def test_real_odometry_sequence_00():
    records, skipped = scan(ODOMETRY_REAL)
    assert skipped == [] and len(records) == 20
    assert records[0].frame_id == "odometry_00_000000" and records[-1].frame_id == "odometry_00_000019"
    assert (records[0].width, records[0].height) == (1241, 376)
    frame = load_frame(ODOMETRY_REAL, records[7])
    assert frame.calib.fx == pytest.approx(718.856) and frame.calib.cx == pytest.approx(607.1928)
    # baseline of the colour pair from P2/P3: (45.38225 + 337.2877) / 718.856 m
    assert frame.calib.baseline == pytest.approx((45.38225 + 337.2877) / 718.856, rel=1e-9)
    assert frame.left.shape == (376, 1241, 3) and not np.array_equal(frame.left, frame.right)
    manifest = build_manifest(ODOMETRY_REAL)  # one sequence: every frame in one split
    assert set(manifest.rows["split"]) == {"train"} and manifest.rows["drive"].unique().tolist() == ["00"]
