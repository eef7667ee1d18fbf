"""Issue 21 item 12: a calibration whose image size or principal point does not fit the image is an
error naming the file, never labels (main: 320x96 images with a 1242x375 calibration labelled every
frame from the rig prior, with 0 ground pixels, exit 0)."""

from __future__ import annotations

import re

import pytest
from click.testing import CliRunner

from labels.errors import FrameError
from pipeline.inputs.calib import stereo_calibration
from pipeline.cli import main
from pipeline.inputs.kitti import load_frame
from pipeline.inputs.manifest import build_manifest
from pipeline.synth import SynthConfig, write_synth

KITTI_P2 = "P_rect_02: 7.215377e+02 0 6.095593e+02 0 0 7.215377e+02 1.728540e+02 0 0 0 1 0"
KITTI_P3 = "P_rect_03: 7.215377e+02 0 6.095593e+02 -3.875744e+02 0 7.215377e+02 1.728540e+02 0 0 0 1 0"


def write_calib(path, *lines):
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("lines, fragment", [
    ((KITTI_P2, KITTI_P3, "S_rect_02: 1.242e+03 3.75e+02"), "S_rect_02 says the images are 1242x375, the image is 320x96"),
    ((KITTI_P2, KITTI_P3), r"principal point \(609.559, 172.854\) lies outside the 320x96 image"),
], ids=["s_rect", "principal-point"])
def test_a_calibration_of_other_images_is_refused(tmp_path, lines, fragment):
    path = write_calib(tmp_path / "c.txt", *lines)
    with pytest.raises(FrameError, match=f"c.txt: .*{fragment}"):
        stereo_calibration(path, "P_rect_02", "P_rect_03", 320, 96)
    stereo_calibration(path, "P_rect_02", "P_rect_03", 1242, 375)  # of its own images it is fine


@pytest.fixture()
def root(tmp_path):
    root = tmp_path / "k"
    write_synth(root, SynthConfig(frames=2, layout="stereo2015", width=320, height=96, seed=1), progress=False)
    return root


def _full_size_calibration(root) -> None:
    """Every calibration file replaced by KITTI's 1242x375 one (S_rect_02 included)."""
    for path in root.rglob("calib_cam_to_cam/*.txt"):
        text = path.read_text()
        text = re.sub(r"S_rect_02: .*", "S_rect_02: 1.242000e+03 3.750000e+02", text)
        text = re.sub(r"P_rect_02: .*", KITTI_P2, text)
        path.write_text(re.sub(r"P_rect_03: .*", KITTI_P3, text))


def test_labels_on_a_root_with_a_full_size_calibration_labels_nothing(root, tmp_path):
    _full_size_calibration(root)
    result = CliRunner().invoke(main, ["labels", str(root), "--out", str(tmp_path / "out"), "--depth", "gt",
                                       "--no-progress"])
    assert result.exit_code == 1 and "Traceback" not in result.output, result.output  # main: exit 0
    assert "000000.txt: S_rect_02 says the images are 1242x375, the image is 320x96" in result.output
    assert not (tmp_path / "out").exists()


def test_a_frame_whose_calibration_changed_after_the_scan_fails_naming_it(root):
    manifest = build_manifest(root)
    _full_size_calibration(root)
    with pytest.raises(FrameError, match="calib_cam_to_cam/000000.txt: S_rect_02 says the images are 1242x375"):
        load_frame(root, manifest.rows.iloc[0].to_dict())
