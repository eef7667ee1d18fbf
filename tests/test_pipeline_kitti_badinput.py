"""Bad input: each case gives a one-line error naming the file and the cause, through the CLI."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

from labels.errors import FrameError
from pipeline.inputs.kitti import load_frame, scan

from _foundation_helpers import copy_root, make_root, run_cli

IDX = "000001"
LEFT = f"training/image_2/{IDX}_10.png"
RIGHT = f"training/image_3/{IDX}_10.png"
CALIB = f"training/calib_cam_to_cam/{IDX}.txt"
GT = f"training/disp_occ_0/{IDX}_10.png"


def _edit_calib(root, fn):
    path = root / CALIB
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _set_tx(lines, key, value):
    out = []
    for line in lines:
        if line.startswith(key + ":"):
            nums = line.split(":", 1)[1].split()
            nums[3] = value
            line = f"{key}: " + " ".join(nums)
        out.append(line)
    return out


def _tx(root, key):
    line = next(l for l in (root / CALIB).read_text().splitlines() if l.startswith(key + ":"))
    return line.split(":", 1)[1].split()[3]


CASES = {
    "missing right image": (RIGHT, "right image missing", lambda r: (r / RIGHT).unlink()),
    "truncated PNG": (LEFT, "truncated PNG", lambda r: (r / LEFT).write_bytes((r / LEFT).read_bytes()[:500])),
    "not a PNG": (LEFT, "not a PNG", lambda r: (r / LEFT).write_bytes(b"GIF89a" + b"\0" * 100)),
    "missing calibration key": (CALIB, "missing calibration key P_rect_03",
                                lambda r: _edit_calib(r, lambda ls: [l for l in ls if not l.startswith("P_rect_03")])),
    "wrong count of numbers": (CALIB, "has 11 numbers, expected 12",
                               lambda r: _edit_calib(r, lambda ls: [l.rsplit(" ", 1)[0] if l.startswith("P_rect_02")
                                                                    else l for l in ls])),
    "non-numeric calibration": (CALIB, "non-numeric", lambda r: _edit_calib(
        r, lambda ls: [("P_rect_02: " + "x " * 12) if l.startswith("P_rect_02") else l for l in ls])),
    "zero baseline": (CALIB, "must be positive", lambda r: _edit_calib(r, lambda ls: _set_tx(ls, "P_rect_03", "0"))),
    "negative baseline": (CALIB, "must be positive",
                          lambda r: _edit_calib(r, lambda ls: _set_tx(ls, "P_rect_03", _tx(r, "P_rect_03")[1:]))),
    "left/right size mismatch": (RIGHT, "differs from left image",
                                 lambda r: cv2.imwrite(str(r / RIGHT), np.zeros((40, 100, 3), np.uint8))),
    "GT size mismatch": (GT, "GT size", lambda r: cv2.imwrite(str(r / GT), np.zeros((40, 100), np.uint16))),
}


@pytest.fixture(scope="module")
def good_root(tmp_path_factory):
    return make_root(tmp_path_factory.mktemp("bad") / "good", "stereo2015", frames=3, width=128, height=48)


@pytest.mark.parametrize("case", list(CASES))
def test_bad_frame_is_skipped_listed_and_fatal_under_strict(case, good_root, tmp_path):
    bad_file, cause, corrupt = CASES[case]
    root = copy_root(good_root, tmp_path / "root")
    record = next(r for r in scan(good_root)[0] if r.frame == IDX)
    corrupt(root)

    result = run_cli("manifest", root, "-o", tmp_path / "m.csv")
    assert result.exit_code == 0, result.output
    skipped = [line for line in result.output.splitlines() if line.startswith("skipped ")]
    assert len(skipped) == 1 and bad_file in skipped[0] and cause in skipped[0], result.output
    assert "2 frames" in result.output and "1 skipped" in result.output

    strict = run_cli("manifest", root, "-o", tmp_path / "s.csv", "--strict")
    assert strict.exit_code != 0 and not (tmp_path / "s.csv").exists()
    message = strict.output.strip()
    assert len(message.splitlines()) == 1 and bad_file in message and cause in message, message

    with pytest.raises(FrameError) as info:
        load_frame(root, record)
    assert bad_file in str(info.value) and "\n" not in str(info.value)


def test_corrupt_png_data_needs_decode(good_root, tmp_path):
    root = copy_root(good_root, tmp_path / "root")
    data = bytearray((root / LEFT).read_bytes())
    data[60:400] = bytes(340)  # inside IDAT: header and IEND stay intact
    (root / LEFT).write_bytes(bytes(data))
    assert run_cli("manifest", root, "-o", tmp_path / "m.csv", "--strict").exit_code == 0
    decoded = run_cli("manifest", root, "-o", tmp_path / "d.csv", "--strict", "--decode")
    assert decoded.exit_code != 0 and LEFT in decoded.output and "cannot decode" in decoded.output


def test_missing_root(tmp_path):
    missing = run_cli("manifest", tmp_path / "nowhere", "-o", tmp_path / "m.csv")
    assert missing.exit_code != 0 and "nowhere" in missing.output and "does not exist" in missing.output


def test_unknown_layout(tmp_path):
    (tmp_path / "junk" / "photos").mkdir(parents=True)
    unknown = run_cli("manifest", tmp_path / "junk", "-o", tmp_path / "m.csv")
    assert unknown.exit_code != 0 and "unknown KITTI layout" in unknown.output
    assert len(unknown.output.strip().splitlines()) == 1


def test_raw_date_without_calibration(tmp_path):
    root = make_root(tmp_path / "raw", "raw", frames=3, width=64, height=32)
    (root / "2011_09_26" / "calib_cam_to_cam.txt").unlink()
    result = run_cli("manifest", root, "-o", tmp_path / "m.csv")
    assert result.exit_code != 0 and "no usable stereo frames (3 skipped" in result.output
    assert "calib_cam_to_cam.txt: calibration file not found" in result.output


def test_raw_frame_without_right_image(tmp_path):
    root = make_root(tmp_path / "raw", "raw", frames=3, width=64, height=32, drives=1)
    shutil.rmtree(root / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_03")
    result = run_cli("manifest", root, "-o", tmp_path / "m.csv", "--json")
    assert result.exit_code != 0 and "right image missing" in result.output


def test_root_one_level_too_deep_gets_a_hint(good_root, tmp_path):
    raw = make_root(tmp_path / "raw", "raw", frames=1, width=64, height=32)
    date = run_cli("manifest", raw / "2011_09_26", "-o", tmp_path / "m.csv")
    assert date.exit_code != 0 and "raw date folder; pass its parent" in date.output
    subset = run_cli("manifest", good_root / "training", "-o", tmp_path / "m.csv")
    assert subset.exit_code != 0 and "benchmark subset folder" in subset.output
