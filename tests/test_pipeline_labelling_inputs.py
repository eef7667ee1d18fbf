"""Issue 11 section 2: inputs `labels` must refuse or report (an odd frame size, a frame smaller
than one quadtree cell, an implausible rig, impossible manifest numbers, a GT map with no valid
pixel).  Each test failed on main before the fix."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.errors import FrameError
from pipeline.inputs.calib import stereo_calibration
from pipeline.cli import main
from pipeline.depth.backends import make_backend
from pipeline.base.frames import StereoFrame
from pipeline.labelling.run import LabelRunConfig, run_labelling
from pipeline.labelling.work import target_size
from pipeline.inputs.manifest import build_manifest, write_manifest
from pipeline.shards.store import ShardReader, read_index
from pipeline.synth import SynthConfig, write_synth
from pipeline.synth.writer import calib_text
from tests._labels_helpers import FakeManifest

CONFIG = LabelConfig(disparity_tolerance=0.1)


def run(out, manifest, **kwargs):
    return run_labelling(manifest, out, make_backend("gt"), CONFIG,
                         LabelRunConfig(frames_per_shard=kwargs.pop("frames_per_shard", 4), progress=False, **kwargs))


class OddManifest(FakeManifest):
    """FakeManifest whose row `odd` is a (width, height) frame of its own; `no_gt` rows have an
    all-zero GT disparity map (no valid pixel)."""

    def __init__(self, n: int, odd: dict[int, tuple[int, int]] | None = None, no_gt: tuple[int, ...] = ()) -> None:
        super().__init__(n)
        self.odd, self.no_gt = odd or {}, set(no_gt)
        for i, (w, h) in self.odd.items():
            self.rows.loc[i, ["width", "height"]] = [w, h]
        self.content_hash = f"{self.content_hash}-{sorted(self.odd.items())}-{sorted(self.no_gt)}"

    def load_frame(self, i: int) -> StereoFrame:
        frame = super().load_frame(i)
        if i in self.odd:
            w, h = self.odd[i]
            image = np.ascontiguousarray(frame.left[:h, :w])
            calib = Calibration(frame.calib.fx, frame.calib.fy, w / 2, h / 2, frame.calib.baseline, w, h)
            frame = StereoFrame(frame.frame_id, frame.layout, image, image.copy(), calib,
                                np.ascontiguousarray(frame.gt_disparity[:h, :w]), drive=frame.drive)
        if i in self.no_gt:
            frame = StereoFrame(frame.frame_id, frame.layout, frame.left, frame.right, frame.calib,
                                np.zeros_like(frame.gt_disparity), drive=frame.drive)
        return frame


def failures_csv(out: Path) -> str:
    return (out / "failures.csv").read_text()


# --- the run's crop ------------------------------------------------------------------------------

def test_the_runs_crop_is_the_size_most_frames_give():
    cfg = LabelConfig()
    assert target_size([(320, 96), (70, 40), (320, 96)], cfg) == (320, 96)
    assert target_size([(70, 40), (330, 100), (1242, 375), (1241, 376)], cfg) == (1216, 352)  # 2 of 4 agree
    assert target_size([(70, 40), (330, 100)], cfg) == (64, 32)  # a tie: the first frame's
    assert target_size([(20, 20)], cfg) == (32, 32)  # no frame holds a cell: every frame fails


def test_one_odd_frame_fails_instead_of_shrinking_every_crop(tmp_path):
    summary = run(tmp_path, OddManifest(5, odd={2: (70, 40)}))
    index = read_index(tmp_path)
    assert (index["image_width"], index["image_height"]) == (320, 96)  # main: 64x32 for every frame
    assert index["num_frames"] == 4
    assert [f[0] for f in summary.failures] == ["stereo2015_training_000002"]
    assert "frame 70x40 is smaller than the run's crop 320x96" in failures_csv(tmp_path)


def test_frame_smaller_than_one_cell_is_a_failure_not_a_run_abort(tmp_path):
    summary = run(tmp_path, OddManifest(4, odd={1: (20, 20)}))  # main: FrameError, the run aborted
    assert read_index(tmp_path)["num_frames"] == 3
    assert summary.failures == [("stereo2015_training_000001",
                                 "FrameError: frame 20x20 is smaller than one 32x32 quadtree cell")]


@pytest.fixture
def synth_root(tmp_path) -> Path:
    root = tmp_path / "kitti"
    write_synth(root, SynthConfig(frames=3, layout="stereo2015", width=320, height=96, seed=4), progress=False)
    return root


def labels_cli(source: Path, out: Path):
    return CliRunner().invoke(main, ["labels", str(source), "--out", str(out), "--depth", "gt", "--no-progress"])


def test_tiny_frame_in_a_root_is_named_and_the_rest_labelled(tmp_path, synth_root):
    train = synth_root / "training"
    tiny = np.zeros((20, 20, 3), np.uint8)
    for folder in ("image_2", "image_3"):
        cv2.imwrite(str(train / folder / "000009_10.png"), tiny)
    shutil.copy(train / "calib_cam_to_cam" / "000000.txt", train / "calib_cam_to_cam" / "000009.txt")
    out = tmp_path / "out"
    result = labels_cli(synth_root, out)
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output
    assert "Traceback" not in result.output
    assert "training/image_2/000009_10.png" in result.output  # main: aborted naming no file
    assert read_index(out)["num_frames"] == 3 and "000009_10.png" in failures_csv(out)


# --- implausible rigs ----------------------------------------------------------------------------

def write_rig(path: Path, **change) -> None:
    rig = dict(fx=721.5, fy=721.5, cx=160.0, cy=48.0, baseline=0.54, width=320, height=96)
    path.write_text(calib_text(Calibration(**{**rig, **change})) + "\n")


@pytest.mark.parametrize("change, words", [
    (dict(baseline=5.4e-12), "baseline 5.4e-12 m is outside 0.01..5.0 m"),
    (dict(baseline=540.0), "baseline 540 m"),
    (dict(fx=0.0045, fy=0.0045), "focal length fx=0.0045 px"),
    (dict(fx=2e6, fy=2e6), "focal length fx=2e+06 px"),
])
def test_implausible_rig_is_refused_naming_the_calibration(tmp_path, change, words):
    path = tmp_path / "calib.txt"
    write_rig(path, **change)
    with pytest.raises(FrameError, match="^" + re.escape(f"{path}: implausible stereo rig: {words}")):
        stereo_calibration(path, "P_rect_02", "P_rect_03", 320, 96)
    write_rig(path)
    assert stereo_calibration(path, "P_rect_02", "P_rect_03", 320, 96).baseline == pytest.approx(0.54)


def test_root_with_an_implausible_baseline_is_refused(tmp_path, synth_root):
    for calib in (synth_root / "training" / "calib_cam_to_cam").glob("*.txt"):
        write_rig(calib, baseline=5.4e-12)
    out = tmp_path / "out"
    result = labels_cli(synth_root, out)
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.output
    assert "calib_cam_to_cam/000000.txt: implausible stereo rig: baseline 5.4e-12 m" in result.output
    assert not out.exists()  # main: labelled, every frame 100 % ground


# --- manifests -----------------------------------------------------------------------------------

@pytest.mark.parametrize("column, value", [("height", -96), ("width", "abc"), ("baseline", 5.4e-12), ("width", 320.5)])
def test_impossible_manifest_number_is_one_line_naming_row_and_column(tmp_path, synth_root, column, value):
    manifest = build_manifest(synth_root)
    rows = manifest.rows.astype({column: object})
    rows.loc[1, column] = value
    manifest.rows = rows
    path = tmp_path / "m.csv"
    write_manifest(manifest, path)
    result = labels_cli(path, tmp_path / "out")
    assert result.exit_code == 1 and isinstance(result.exception, SystemExit), result.exception  # main: OverflowError
    assert result.output.startswith(f"Error: {path}: row 1 (stereo2015_training_000001) column {column}: ")
    assert len(result.output.strip().splitlines()) == 1


# --- ground truth with no valid pixel ------------------------------------------------------------

def test_gt_map_with_no_valid_pixel_is_a_failure_not_an_all_ignore_frame(tmp_path):
    summary = run(tmp_path, OddManifest(4, no_gt=(2,)))
    assert [f[0] for f in summary.failures] == ["stereo2015_training_000002"]  # main: stored, all 255
    assert "has no valid pixel" in failures_csv(tmp_path)
    reader = ShardReader(tmp_path / "shard-00000.h5")
    assert "stereo2015_training_000002" not in reader.frame_ids
    assert all((reader.read_label(i) != 255).any() for i in range(len(reader)))
