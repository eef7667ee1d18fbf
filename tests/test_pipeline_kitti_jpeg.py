"""KITTI roots whose frames are JPEG (monodepth2's conversion: quality 92, same names, `.jpg`).

Every layout is read from JPEG frames as from PNG; the PNG wins where a frame has both; image files
the reader does not take are counted with the reason, and a root of only such files says so.
"""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np
import pytest

from labels.errors import FrameError
from pipeline.base.jpeg_header import jpeg_size
from pipeline.inputs.kitti import detect_layout, load_frame, scan, scan_root
from pipeline.inputs.manifest import build_manifest, read_manifest, sidecar_path

from _foundation_helpers import make_root, run_cli, to_object, to_odometry, to_stereo2012

IMAGE_DIRS = ("image_02", "image_03", "image_2", "image_3", "colored_0", "colored_1")


def to_jpeg(root, keep_png: bool = False, suffix: str = ".jpg"):
    """Convert every frame image under `root` to JPEG quality 92 as monodepth2 does (GT stays PNG)."""
    for png in sorted(root.rglob("*.png")):
        if not {png.parent.name, png.parent.parent.name} & set(IMAGE_DIRS) or "proj_depth" in png.parts:
            continue
        image = cv2.imread(str(png), cv2.IMREAD_COLOR)
        assert cv2.imwrite(str(png.with_suffix(suffix)), image, [cv2.IMWRITE_JPEG_QUALITY, 92])
        if not keep_png:
            png.unlink()
    return root


@pytest.fixture(scope="module")
def roots(tmp_path_factory):
    base = tmp_path_factory.mktemp("jpeg")
    s2015 = make_root(base / "stereo2015", "stereo2015", frames=3, seed=2)
    png = {
        "raw": make_root(base / "raw", "raw", frames=4, seed=2, drives=2),
        "stereo2015": s2015,
        "stereo2012": to_stereo2012(s2015, base / "stereo2012"),
        "object": to_object(s2015, base / "object"),
        "odometry": to_odometry(s2015, base / "odometry"),
    }
    jpg = {}
    for layout, root in png.items():
        jpg[layout] = base / f"{layout}-jpg"
        shutil.copytree(root, jpg[layout])
        to_jpeg(jpg[layout])
    return png, jpg


@pytest.mark.parametrize("layout", ["raw", "stereo2015", "stereo2012", "object", "odometry"])
def test_every_layout_reads_jpeg_frames(layout, roots):
    png_root, jpg_root = roots[0][layout], roots[1][layout]
    assert detect_layout(jpg_root) == layout
    result = scan_root(jpg_root)
    assert result.skipped == [] and result.ignored == []
    png_records, _ = scan(png_root)
    assert [r.frame_id for r in result.records] == [r.frame_id for r in png_records]
    for rec, png_rec in zip(result.records, png_records):
        assert rec.left.endswith(".jpg") and rec.right.endswith(".jpg")
        assert rec.gt == png_rec.gt  # GT maps stay PNG, found by the frame's name
        assert (rec.width, rec.height, rec.fx, rec.baseline) == (png_rec.width, png_rec.height, png_rec.fx,
                                                                 png_rec.baseline)
        frame = load_frame(jpg_root, rec)
        expected = cv2.imread(str(jpg_root / rec.left), cv2.IMREAD_COLOR)[:, :, ::-1]
        np.testing.assert_array_equal(frame.left, expected)
        # quality 92 keeps the scene: the decoded JPEG is close to the PNG it came from
        diff = np.abs(frame.left.astype(int) - load_frame(png_root, png_rec).left.astype(int))
        assert diff.mean() < 4


def test_manifest_of_a_jpeg_raw_root_through_the_cli(roots, tmp_path):
    out = tmp_path / "m.csv"
    result = run_cli("manifest", roots[1]["raw"], "-o", out)
    assert result.exit_code == 0, result.output
    assert "4 frames" in result.output
    manifest = read_manifest(out)
    assert manifest.rows["left"].str.endswith(".jpg").all() and manifest.rows["has_gt"].all()
    assert "ignored_files" not in json.loads(sidecar_path(out).read_text())


def test_png_is_read_where_a_frame_has_both(roots, tmp_path):
    root = to_jpeg(shutil.copytree(roots[0]["raw"], tmp_path / "both"), keep_png=True)
    result = scan_root(root)
    assert len(result.records) == 4 and all(r.left.endswith(".png") for r in result.records)
    assert result.ignored == [dict(reason=".jpg beside a .png of the same frame (.png is read)", count=8,
                                   example="2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000.jpg")]
    out = tmp_path / "m.csv"
    cli = run_cli("manifest", root, "-o", out)
    assert cli.exit_code == 0
    assert "skipped 8 files: .jpg beside a .png of the same frame (.png is read); e.g. " in cli.output


def test_one_side_png_the_other_jpeg(roots, tmp_path):
    root = shutil.copytree(roots[0]["stereo2015"], tmp_path / "mixed")
    to_jpeg(root / "training" / "image_3")  # right images only
    records = scan_root(root).records
    assert [(r.left[-4:], r.right[-4:]) for r in records] == [(".png", ".jpg")] * 3
    assert load_frame(root, records[0]).gt_disparity is not None


def test_root_of_unread_images_says_how_many_and_why(roots, tmp_path):
    root = shutil.copytree(roots[1]["raw"], tmp_path / "bmp")
    for jpg in sorted(root.rglob("*.jpg")):
        cv2.imwrite(str(jpg.with_suffix(".bmp")), cv2.imread(str(jpg)))
        jpg.unlink()
    result = run_cli("manifest", root, "-o", tmp_path / "m.csv")
    assert result.exit_code != 0
    line = result.output.strip()
    assert "no usable stereo frames (0 skipped; skipped 8 files: .bmp is not read (frames are " in line
    assert "\n" not in line and "Traceback" not in line


def test_names_outside_the_pattern_and_multiview_frames_are_counted(roots, tmp_path):
    root = shutil.copytree(roots[1]["stereo2015"], tmp_path / "mv")
    shutil.copy(root / "training/image_2/000000_10.jpg", root / "training/image_2/000000_11.jpg")
    shutil.copy(root / "training/image_2/000000_10.jpg", root / "training/image_2/left.jpg")
    (root / "training/image_2/notes.txt").write_text("not an image\n")
    manifest = build_manifest(root)
    assert len(manifest) == 3
    reasons = {r["reason"]: r["count"] for r in manifest.meta["ignored_files"]}
    assert reasons == {"multi-view frames other than <id>_10 are not read (GT is for _10)": 1,
                       "name is not <6 digits>_10.png|.jpg|.jpeg": 1}


@pytest.mark.parametrize("edit, reason", [
    (lambda b: b[: len(b) // 2], "truncated JPEG"),
    (lambda b: b"GIF89a" + b"\0" * 100, "not a JPEG"),
    (lambda b: b[:2] + b"\0" * 50 + b"\xff\xd9", "corrupt JPEG"),
])
def test_bad_jpeg_frames_are_skipped_with_the_reason(roots, tmp_path, edit, reason):
    root = shutil.copytree(roots[1]["stereo2015"], tmp_path / "bad")
    left = root / "training/image_2/000001_10.jpg"
    left.write_bytes(edit(left.read_bytes()))
    records, skipped = scan(root)
    assert len(records) == 2
    assert skipped == [("training/image_2/000001_10.jpg", pytest.approx(skipped[0][1]))]
    assert str(left) in skipped[0][1] and reason in skipped[0][1]


@pytest.mark.parametrize("params", [[], [cv2.IMWRITE_JPEG_PROGRESSIVE, 1], [cv2.IMWRITE_JPEG_QUALITY, 30]])
def test_jpeg_size_reads_the_frame_header(tmp_path, params):
    image = np.random.default_rng(0).integers(0, 255, (37, 61, 3), dtype=np.uint8)
    path = tmp_path / "x.jpg"
    assert cv2.imwrite(str(path), image, params)
    assert jpeg_size(path) == (61, 37)
    with pytest.raises(FrameError, match="file not found"):
        jpeg_size(tmp_path / "missing.jpg")
