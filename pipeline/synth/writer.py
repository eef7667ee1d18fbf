"""Writing synthetic scenes as a KITTI root (raw or stereo 2015 layout) plus our exact truth in gt/.

    raw:        2011_09_26/calib_cam_to_cam.txt
                2011_09_26/2011_09_26_drive_<NNNN>_sync/image_02|image_03/data/<10 digits>.png
                2011_09_26/<drive>/proj_depth/groundtruth/image_02/<frame>.png   (depth m * 256)
    stereo2015: training/image_2|image_3/<6 digits>_10.png, training/disp_occ_0|disp_noc_0/<id>_10.png,
                training/calib_cam_to_cam/<id>.txt
    both:       gt/depth/<frame_id>.npy, gt/semantic/<frame_id>.png, gt/synth.json (config, provenance)
    curved:     gt/surface/<frame_id>.png (render.SURFACE_NAMES); synth.json's frames[i]["road"] holds
                the frame's road.Road fields

The whole root is rendered into a temporary directory beside OUT and renamed into place at the end.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from labels.calibration import Calibration
from pipeline import __version__
from pipeline.inputs.calib import format_calib_line
from pipeline.base.io_utils import atomic_path, atomic_write_text, config_hash
from pipeline.base.pngio import write_gray, write_rgb, write_uint16_scaled
from pipeline.synth.config import SynthConfig, SynthError
from pipeline.synth.render import RenderedFrame, render_frame
from pipeline.synth.road import sample_road
from pipeline.synth.scene import drive_style, sample_scene

__all__ = ["write_synth", "frame_plan", "calib_text", "RAW_DATE_NAME"]

RAW_DATE_NAME = "2011_09_26"
_ROAD_STREAM = 1  # a curved road's draws: a stream of their own beside the scene's [seed, group, index + 1]


def frame_plan(config: SynthConfig) -> list[dict[str, Any]]:
    """Per frame: frame_id, group (drive index, or frame index for stereo2015), index in its group,
    and the relative paths it is written to."""
    plan = []
    if config.layout == "raw":
        sizes = [len(a) for a in np.array_split(np.arange(config.frames), config.num_drives)]
        for group, size in enumerate(sizes):
            drive = f"{RAW_DATE_NAME}_drive_{group + 1:04d}_sync"
            for j in range(size):
                name = f"{j:010d}"
                base = f"{RAW_DATE_NAME}/{drive}"
                plan.append(dict(frame_id=f"{drive}_{name}", group=group, index=j, paths={
                    "left": f"{base}/image_02/data/{name}.png", "right": f"{base}/image_03/data/{name}.png",
                    "depth_png": f"{base}/proj_depth/groundtruth/image_02/{name}.png"}))
    else:
        for i in range(config.frames):
            name = f"{i:06d}"
            plan.append(dict(frame_id=f"stereo2015_training_{name}", group=i, index=0, paths={
                "left": f"training/image_2/{name}_10.png", "right": f"training/image_3/{name}_10.png",
                "disp_occ": f"training/disp_occ_0/{name}_10.png", "disp_noc": f"training/disp_noc_0/{name}_10.png",
                "calib": f"training/calib_cam_to_cam/{name}.txt"}))
    return plan


def calib_text(calib: Calibration) -> str:
    """A KITTI calib_cam_to_cam file for the rig: rectified cameras 02 (left) and 03 (right)."""
    lines = ["calib_time: qseg synthetic rig"]
    for cam, tx in (("02", 0.0), ("03", -calib.fx * calib.baseline)):
        proj = np.array([[calib.fx, 0, calib.cx, tx], [0, calib.fy, calib.cy, 0], [0, 0, 1, 0]])
        # 12 digits, not KITTI's 6: the rig's baseline must read back as exactly as the GT was made
        lines += [format_calib_line(f"S_rect_{cam}", np.array([calib.width, calib.height])),
                  format_calib_line(f"R_rect_{cam}", np.eye(3)), format_calib_line(f"P_rect_{cam}", proj, 12)]
    return "\n".join(lines) + "\n"


def write_synth(out: str | os.PathLike, config: SynthConfig, overwrite: bool = False, progress: bool = True) -> dict:
    """Render config.frames frames into the KITTI root `out`; returns a summary (frames, seconds).

    Raises SynthError if `out` exists and is not empty (unless overwrite)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise SynthError(f"{out}: exists and is not a directory")
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        raise SynthError(f"{out}: directory exists and is not empty (pass --overwrite to replace it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        summary = _render_all(tmp, config, progress)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return summary


def _render_all(root: Path, config: SynthConfig, progress: bool) -> dict:
    calib = config.calibration()
    plan = frame_plan(config)
    if config.layout == "raw":
        atomic_write_text(root / RAW_DATE_NAME / "calib_cam_to_cam.txt", calib_text(calib))
    styles: dict[int, dict] = {}
    frames_meta, render_s = [], 0.0
    for item in tqdm(plan, desc="synth", unit="frame", disable=not progress):
        group = item["group"]
        if group not in styles:
            styles[group] = drive_style(np.random.default_rng([config.seed, group]))
        rng = np.random.default_rng([config.seed, group, item["index"] + 1])
        road = None
        if config.road == "curved":
            road = sample_road(np.random.default_rng([config.seed, group, item["index"] + 1, _ROAD_STREAM]),
                               styles[group]["lane_width"])
        scene = sample_scene(rng, styles[group], *(math.radians(a) for a in
                             (config.pitch_std_deg, config.roll_std_deg, config.yaw_std_deg)), road=road)
        start = time.perf_counter()
        rendered = render_frame(scene, calib, config.camera_height)
        render_s += time.perf_counter() - start
        _write_frame(root, item, rendered, calib, config)
        frames_meta.append(dict(frame_id=item["frame_id"], pitch_deg=math.degrees(scene.pitch),
                                roll_deg=math.degrees(scene.roll), yaw_deg=math.degrees(scene.yaw),
                                objects=len(scene.boxes) + len(scene.poles)))
        if road is not None:
            frames_meta[-1]["road"] = road.to_dict()
    meta = dict(generator="qseg synth", qseg_version=__version__, config=config.to_dict(),
                config_hash=config_hash(config.to_dict()), camera_height=config.camera_height,
                calibration=dict(zip(("fx", "fy", "cx", "cy", "baseline"), calib.as_array().tolist())),
                frames=frames_meta)
    atomic_write_text(root / "gt" / "synth.json", json.dumps(meta, indent=1, sort_keys=True) + "\n")
    return dict(frames=len(plan), layout=config.layout, render_seconds=render_s,
                render_seconds_per_frame=render_s / len(plan))


def _write_frame(root: Path, item: dict, r: RenderedFrame, calib: Calibration, config: SynthConfig) -> None:
    paths = item["paths"]
    write_rgb(root / paths["left"], r.left)
    write_rgb(root / paths["right"], r.right)
    if config.layout == "raw":
        # KITTI depth PNG caps at 65535 / 256 = 256 m; the writer leaves farther road points invalid
        write_uint16_scaled(root / paths["depth_png"], np.where(np.isfinite(r.depth), r.depth, 0))
    else:
        write_uint16_scaled(root / paths["disp_occ"], r.disp_occ)
        write_uint16_scaled(root / paths["disp_noc"], r.disp_noc)
        atomic_write_text(root / paths["calib"], calib_text(calib))
    with atomic_path(root / "gt" / "depth" / f"{item['frame_id']}.npy") as tmp:
        with open(tmp, "wb") as f:
            np.save(f, r.depth.astype(np.float32))
    write_gray(root / "gt" / "semantic" / f"{item['frame_id']}.png", r.semantic)
    if r.surface is not None:
        write_gray(root / "gt" / "surface" / f"{item['frame_id']}.png", r.surface)
