"""Frame ids of a manifest are unique, and frames the raw scan does not take are counted (issue 31).

A raw root where a drive folder sits under a date folder its name does not carry (a drive copied into
another date, a date folder that is a symlink to another one) gave two frames one id: `manifest`
wrote the file, and every later stage refused it ("frame id ... appears twice").  Frames in drive
folders whose name is outside the raw pattern were dropped without a count.
"""

from __future__ import annotations

import shutil

import pytest

from pipeline.inputs import kitti
from pipeline.inputs.manifest import ManifestError, build_manifest, read_manifest

from _foundation_helpers import copy_root, make_root, run_cli

DATE = "2011_09_26"


@pytest.fixture(scope="module")
def raw_root(tmp_path_factory):
    return make_root(tmp_path_factory.mktemp("ids") / "raw", "raw", frames=3, seed=0)


def _drives(root):
    return sorted(p for p in (root / DATE).iterdir() if p.is_dir())


def _skipped_lines(result) -> list[str]:
    return [line for line in result.output.splitlines() if line.startswith("skipped ")]


def _manifest_ok(root, tmp_path):
    result = run_cli("manifest", root, "-o", tmp_path / "m.csv")
    assert result.exit_code == 0, result.output
    rows = read_manifest(tmp_path / "m.csv").rows  # main: wrote it, then "frame id ... appears twice"
    assert not rows["frame_id"].duplicated().any()
    return result, rows


def test_a_drive_under_a_date_folder_its_name_does_not_carry_is_counted_not_doubled(raw_root, tmp_path):
    root = copy_root(raw_root, tmp_path / "root")
    other = root / "2011_09_28"
    other.mkdir()
    shutil.copy(root / DATE / "calib_cam_to_cam.txt", other)
    copied = shutil.copytree(_drives(root)[0], other / _drives(root)[0].name)  # a 2011_09_26 drive in 2011_09_28/
    result, rows = _manifest_ok(root, tmp_path)
    assert len(rows) == 3
    (line,) = [line for line in _skipped_lines(result) if "date folder" in line]
    assert line.startswith("skipped 2 files:") and "2011_09_28" in line and copied.name in line, line


def test_a_date_folder_reached_twice_through_a_symlink_gives_each_frame_once(raw_root, tmp_path):
    root = copy_root(raw_root, tmp_path / "root")
    (root / "2011_09_29").symlink_to(DATE)
    result, rows = _manifest_ok(root, tmp_path)
    assert len(rows) == 3 and all(rows["date"] == DATE)
    (line,) = [line for line in _skipped_lines(result) if "date folder" in line]
    assert line.startswith("skipped 6 files:") and "2011_09_29" in line, line


def test_frames_in_a_drive_folder_outside_the_pattern_are_counted(raw_root, tmp_path):
    root = copy_root(raw_root, tmp_path / "root")
    odd = root / DATE / f"{DATE}_drive_0009_extract"  # KITTI's unrectified download, or a typo
    shutil.copytree(_drives(root)[0] / "image_02", odd / "image_02")
    shutil.copytree(_drives(root)[0] / "image_03", odd / "image_03")
    result, rows = _manifest_ok(root, tmp_path)
    assert len(rows) == 3
    (line,) = [line for line in _skipped_lines(result) if "drive folder" in line]
    assert line.startswith("skipped 2 files: drive folder name is not <date>_drive_<4 digits>_sync")
    assert f"e.g. {DATE}/{odd.name}/image_02/data/" in line, line
    meta = read_manifest(tmp_path / "m.csv").meta
    assert any(r["count"] == 2 and "drive folder" in r["reason"] for r in meta["ignored_files"])


def test_a_date_folder_outside_the_pattern_is_counted(raw_root, tmp_path):
    root = copy_root(raw_root, tmp_path / "root")
    shutil.copytree(root / DATE, root / "2011-09-26")  # the date with dashes: not read
    result, rows = _manifest_ok(root, tmp_path)
    assert len(rows) == 3
    (line,) = [line for line in _skipped_lines(result) if "2011-09-26" in line]
    assert line.startswith("skipped 6 files: date folder name is not <YYYY>_<MM>_<DD>"), line


def test_two_frames_of_one_id_are_refused_in_one_line(raw_root, tmp_path, monkeypatch):
    """Whatever layout produced them: the manifest is never written with an id twice."""
    real = kitti._raw_candidates
    monkeypatch.setattr(kitti, "_raw_candidates", lambda root, ignored: (lambda c: c + c[:1])(real(root, ignored)))
    with pytest.raises(ManifestError) as info:
        build_manifest(raw_root)
    message = str(info.value)
    assert "\n" not in message and "appears twice" in message and "image_02" in message, message
    result = run_cli("manifest", raw_root, "-o", tmp_path / "m.csv")
    assert result.exit_code != 0 and not (tmp_path / "m.csv").exists()
    assert len(result.output.strip().splitlines()) == 1
