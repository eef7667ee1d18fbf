"""`qseg-pipeline labels` / `index` through the CLI on rendered synthetic scenes, checked against the
renderer's exact truth (road mask and depth) through the library."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from labels.quadtree import IGNORE, decode_quadtree
from pipeline.cli import main
from pipeline.shards.store import ShardReader, read_index
from pipeline.synth import SynthConfig, load_truth, write_synth


@pytest.fixture(scope="module")
def synth_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth") / "kitti"
    # 660x200 is not a multiple of 32: the run must crop to 640x192 (x0 = 10, y0 = 8).
    write_synth(root, SynthConfig(frames=6, layout="stereo2015", width=660, height=200, seed=3), progress=False)
    return root


@pytest.fixture(scope="module")
def gt_shards(synth_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("shards")
    result = CliRunner().invoke(main, ["labels", str(synth_root), "--out", str(out), "--depth", "gt",
                                       "--frames-per-shard", "4", "--no-progress"])
    assert result.exit_code == 0, result.output
    return out


def test_gt_labels_match_the_renderer(synth_root, gt_shards):
    index = read_index(gt_shards)
    assert (index["image_width"], index["image_height"], index["num_frames"]) == (640, 192, 6)
    inter, union = np.zeros(4), np.zeros(4)
    for entry in index["shards"]:
        reader = ShardReader(gt_shards / entry["file"])
        for i in range(len(reader)):
            meta = reader.read_meta(i)
            x0, y0, w, h = meta["crop"]
            assert (x0, y0) == (10, 8)
            depth, semantic = load_truth(synth_root, meta["frame_id"])
            depth, semantic = depth[y0:y0 + h, x0:x0 + w], semantic[y0:y0 + h, x0:x0 + w]
            label = reader.read_label(i)
            # The renderer's truth: its road mask, and exact depth bins (Z) for everything else.
            truth = np.where(semantic == 0, 0, np.digitize(depth, [10.0, 20.0], right=True) + 1)
            ok = label != IGNORE
            for c in range(4):
                inter[c] += ((label == c) & (truth == c) & ok).sum()
                union[c] += (((label == c) | (truth == c)) & ok).sum()
            assert abs(reader.read_meta(i)["ground_plane"][3] + 1.65) < 0.02
            np.testing.assert_array_equal(decode_quadtree(reader.read_levels(i), h, w)[ok], label[ok])
    iou = inter / union
    assert iou[0] >= 0.97, iou
    assert (iou[1:] >= 0.95).all(), iou


@pytest.mark.skipif(shutil.which("h5ls") is None, reason="h5ls (hdf5-tools) is not installed")
def test_h5ls_lists_a_run_shard(gt_shards):
    done = subprocess.run(["h5ls", "-r", str(gt_shards / "shard-00000.h5")], capture_output=True, text=True)
    assert done.returncode == 0 and not done.stderr
    for name in ("/image", "/label", "/level_nodes", "/quadtree/q5/offsets", "/quadtree/q0/value"):
        assert name in done.stdout


def test_image_gzip_deflates_the_image_only(synth_root, gt_shards, tmp_path):
    out = tmp_path / "gz"
    result = CliRunner().invoke(main, ["labels", str(synth_root), "--out", str(out), "--depth", "gt",
                                       "--frames-per-shard", "4", "--image-gzip", "3", "--workers", "2",
                                       "--no-progress"])
    assert result.exit_code == 0, result.output
    index, plain = read_index(out), read_index(gt_shards)
    assert index["config"]["shards"]["image_gzip"] == 3 and plain["config"]["shards"]["image_gzip"] is None
    assert index["config_hash"] != plain["config_hash"]  # resume never mixes the two encodings
    with h5py.File(out / "shard-00000.h5", "r") as f, h5py.File(gt_shards / "shard-00000.h5", "r") as g:
        assert (f["image"].compression, f["image"].compression_opts) == ("gzip", 3)
        assert g["image"].compression is None and g["image"].fletcher32
        assert f["image"].id.get_storage_size() < g["image"].id.get_storage_size()
        np.testing.assert_array_equal(f["image"][()], g["image"][()])
        np.testing.assert_array_equal(f["label"][()], g["label"][()])
    result = CliRunner().invoke(main, ["labels", str(synth_root), "--out", str(tmp_path / "x"), "--depth", "gt",
                                       "--image-gzip", "0"])
    assert result.exit_code == 1 and "--image-gzip 0" in result.output


def test_split_run_and_index_merge(synth_root, gt_shards, tmp_path):
    runner = CliRunner()
    for i in (0, 1):
        result = runner.invoke(main, ["labels", str(synth_root), "--out", str(tmp_path), "--depth", "gt",
                                      "--frames-per-shard", "4", "--num-shards", "2", "--shard-index", str(i),
                                      "--no-progress", "--workers", "2"])
        assert result.exit_code == 0, result.output
    assert not (tmp_path / "index.json").exists()
    result = runner.invoke(main, ["index", str(tmp_path)])
    assert result.exit_code == 0, result.output
    assert read_index(tmp_path)["shards"] == read_index(gt_shards)["shards"]  # same sha256 per shard


def test_failures_set_the_exit_status(synth_root, tmp_path):
    root = tmp_path / "kitti"
    shutil.copytree(synth_root, root)
    (root / "training" / "disp_occ_0" / "000002_10.png").write_bytes(b"not a png")
    out = tmp_path / "out"
    args = ["labels", str(root), "--out", str(out), "--depth", "gt", "--no-progress"]
    result = CliRunner().invoke(main, args)
    assert result.exit_code == 1
    failures = (out / "failures.csv").read_text()
    assert "000002" in failures, failures
    assert read_index(out)["num_frames"] == 5
    assert CliRunner().invoke(main, [*args, "--allow-failures", "1"]).exit_code == 0


def test_bad_output_dir_is_one_line_error(synth_root, tmp_path):
    (tmp_path / "file").write_text("x")
    result = CliRunner().invoke(main, ["labels", str(synth_root), "--out", str(tmp_path / "file" / "out"),
                                       "--depth", "gt", "--no-progress"])
    assert result.exit_code == 1 and "not writable" in result.output


def test_a_missing_stereonet_checkpoint_is_refused(synth_root, tmp_path):
    result = CliRunner().invoke(main, ["labels", str(synth_root), "--out", str(tmp_path), "--depth", "stereonet",
                                       "--checkpoint", str(tmp_path / "nope.pt")])
    assert result.exit_code == 2 and "nope.pt" in result.output


REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata" / "kitti2015-huyaoyu-Tutorial2020_Stereo"


@pytest.mark.skipif(not REALDATA.is_dir(), reason="../shared/realdata (KITTI 2015 sample) is not beside the repo")
def test_real_kitti_frame_through_the_cli(tmp_path):
    result = CliRunner().invoke(main, ["labels", str(REALDATA), "--out", str(tmp_path), "--depth", "gt", "--no-progress"])
    assert result.exit_code == 0, result.output
    reader = ShardReader(tmp_path / "shard-00000.h5")
    meta = reader.read_meta(0)
    assert meta["frame_id"] == "stereo2015_training_000005" and meta["crop"].tolist() == [13, 23, 1216, 352]
    assert meta["ground_source"] == 0 and abs(-meta["ground_plane"][3] - 1.64) <= 0.05
    assert meta["calib"][2] == pytest.approx(609.5593 - 13) and meta["calib"][3] == pytest.approx(172.854 - 23)


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    from pipeline.depth.checkpoint import save_checkpoint
    from stereonet.model import build_model

    from _stereonet_helpers import small_config

    path = tmp_path_factory.mktemp("ckpt") / "net.pt"
    save_checkpoint(path, build_model(small_config()))
    return path


def test_uncertainty_settings_reach_the_fused_backend_and_its_record(synth_root, tiny_checkpoint, tmp_path):
    result = CliRunner().invoke(main, ["labels", str(synth_root), "--out", str(tmp_path), "--depth", "fused",
                                       "--checkpoint", str(tiny_checkpoint), "--no-progress",
                                       "--set", "uncertainty.edge_radius=0", "--set", "uncertainty.hole_factor=1.5"])
    assert result.exit_code == 0, result.output
    recorded = read_index(tmp_path)["config"]["depth"]["uncertainty"]
    assert recorded["edge_radius"] == 0 and recorded["hole_factor"] == 1.5 and recorded["edge_jump"] == 2.0


@pytest.mark.parametrize("depth, item, words", [
    ("gt", "uncertainty.edge_radius=3", "--depth gt reports no uncertainty"),
    ("fused", "uncertainty.edge_radius=-1", "edge_radius must be an integer within 0..64 px, got -1"),
    ("fused", "uncertainty.edge_jump=0", "edge_jump must be a finite number > 0"),
])
def test_bad_uncertainty_settings_are_one_line_before_any_work(synth_root, tiny_checkpoint, tmp_path, depth, item, words):
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["labels", str(synth_root), "--out", str(out), "--depth", depth,
                                       "--checkpoint", str(tiny_checkpoint), "--no-progress", "--set", item])
    assert result.exit_code == 1 and words in result.output, result.output
    assert len(result.output.strip().splitlines()) == 1 and not out.exists()
