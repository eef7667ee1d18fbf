"""A real KITTI GT frame under another name and layout: the renaming half of issue 30's stability check.

`renamed_frame(name, folder)` copies the frame of `real_frames.KITTI_FRAMES[name]` into a one-frame root of
the other benchmark layout (stereo 2015 <-> stereo 2012: other folders, other calibration keys) with
frame id RENAMED_ID, and loads it from there as the labels stage would (scan, manifest, load_frame).  The
pixels, GT and calibration numbers are the same; only the frame's id, layout and paths differ.

    from frame_rename import renamed_frame
"""

from __future__ import annotations

import shutil
from pathlib import Path

from pipeline.base.frames import StereoFrame
from pipeline.inputs.calib import read_calib_file
from pipeline.inputs.manifest import manifest_or_root
from real_frames import KITTI_FRAMES, kitti_root

__all__ = ["RENAMED_ID", "renamed_frame"]

RENAMED_ID = "000123"
# layout: (left, right, calibration folder, (left, right) calibration keys, GT folder)
_LAYOUTS = {
    "stereo2015": ("image_2", "image_3", "calib_cam_to_cam", ("P_rect_02", "P_rect_03"), "disp_occ_0"),
    "stereo2012": ("colored_0", "colored_1", "calib", ("P0", "P1"), "disp_occ"),
}
_OTHER = {"stereo2015": "stereo2012", "stereo2012": "stereo2015"}


def renamed_frame(name: str, folder: Path) -> StereoFrame:
    """The frame `name` loaded from a copy in the other layout under `folder` (made empty first)."""
    root = kitti_root(name)
    manifest = manifest_or_root(root)
    row = manifest.rows[manifest.rows["frame_id"] == KITTI_FRAMES[name][1]].iloc[0]
    if row["layout"] not in _OTHER:
        raise SystemExit(f"{root}: frame {row['frame_id']} is in layout {row['layout']}, not a benchmark layout")
    old, new = _LAYOUTS[row["layout"]], _LAYOUTS[_OTHER[row["layout"]]]
    if folder.exists():
        shutil.rmtree(folder)
    sub = folder / "training"
    for d in (new[0], new[1], new[2], new[4]):
        (sub / d).mkdir(parents=True)
    shutil.copyfile(root / row["left"], sub / new[0] / f"{RENAMED_ID}_10.png")
    shutil.copyfile(root / row["right"], sub / new[1] / f"{RENAMED_ID}_10.png")
    shutil.copyfile(root / row["gt"], sub / new[4] / f"{RENAMED_ID}_10.png")
    entries = read_calib_file(root / row["calib"])
    (sub / new[2] / f"{RENAMED_ID}.txt").write_text(
        "".join(f"{key}: {entries[old_key]}\n" for key, old_key in zip(new[3], old[3])))
    copy = manifest_or_root(folder)
    frame = copy.load_frame(0)
    assert frame.frame_id != row["frame_id"], frame.frame_id
    return frame
