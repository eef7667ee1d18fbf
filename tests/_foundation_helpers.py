"""Shared helpers for the foundation tests (KITTI readers, manifests, synthetic scenes)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
from click.testing import CliRunner

from pipeline.cli import main
from pipeline.synth import SynthConfig, write_synth

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
KITTI2015_REAL = REALDATA / "kitti2015-huyaoyu-Tutorial2020_Stereo"
ODOMETRY_REAL = REALDATA / "kitti-odometry00-ChenJiahao-SLAM-Demo"
SMALL = dict(width=320, height=96)


def run_cli(*args: str):
    """Invoke `qseg-pipeline ARGS` in-process; returns click's Result."""
    return CliRunner().invoke(main, [str(a) for a in args], catch_exceptions=False)


def make_root(path: Path, layout: str = "raw", frames: int = 6, seed: int = 0, **kw) -> Path:
    """A small synthetic KITTI root (320x96 unless width/height are given)."""
    write_synth(path, SynthConfig(frames=frames, layout=layout, seed=seed, **{**SMALL, **kw}), progress=False)
    return path


def copy_root(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


def to_stereo2012(src2015: Path, dst: Path) -> Path:
    """Re-file a synthetic stereo-2015 root in the stereo-2012 layout (colored_0/1, calib P0..P3)."""
    for left in sorted((src2015 / "training" / "image_2").glob("*_10.png")):
        idx = left.name[:6]
        for a, b in (("image_2", "colored_0"), ("image_3", "colored_1"), ("disp_occ_0", "disp_occ"),
                     ("disp_noc_0", "disp_noc")):
            (dst / "training" / b).mkdir(parents=True, exist_ok=True)
            shutil.copy(src2015 / "training" / a / left.name, dst / "training" / b / left.name)
        _write_p_calib(src2015 / "training" / "calib_cam_to_cam" / f"{idx}.txt",
                       dst / "training" / "calib" / f"{idx}.txt", ("P0", "P1", "P2", "P3"))
    return dst


def to_object(src2015: Path, dst: Path) -> Path:
    """Re-file a synthetic stereo-2015 root in the object layout (<id>.png, calib P2/P3, velodyne/)."""
    for left in sorted((src2015 / "training" / "image_2").glob("*_10.png")):
        idx = left.name[:6]
        for a in ("image_2", "image_3"):
            (dst / "training" / a).mkdir(parents=True, exist_ok=True)
            shutil.copy(src2015 / "training" / a / left.name, dst / "training" / a / f"{idx}.png")
        _write_p_calib(src2015 / "training" / "calib_cam_to_cam" / f"{idx}.txt",
                       dst / "training" / "calib" / f"{idx}.txt", ("P0", "P1", "P2", "P3"))
        (dst / "training" / "velodyne").mkdir(exist_ok=True)
        np.zeros((4, 4), np.float32).tofile(dst / "training" / "velodyne" / f"{idx}.bin")
    return dst


def to_odometry(src2015: Path, dst: Path, sequences: tuple[str, ...] = ("00",),
                prefix: str = "dataset/sequences") -> Path:
    """Re-file a synthetic stereo-2015 root in the odometry layout: every sequence gets all its frames
    as <prefix>/NN/image_2|image_3/<6 digits>.png, with a calib.txt (P0..P3) and no GT."""
    lefts = sorted((src2015 / "training" / "image_2").glob("*_10.png"))
    for seq in sequences:
        seq_dir = dst / prefix / seq
        for i, left in enumerate(lefts):
            for a in ("image_2", "image_3"):
                (seq_dir / a).mkdir(parents=True, exist_ok=True)
                shutil.copy(src2015 / "training" / a / left.name, seq_dir / a / f"{i:06d}.png")
        _write_p_calib(src2015 / "training" / "calib_cam_to_cam" / f"{lefts[0].name[:6]}.txt",
                       seq_dir / "calib.txt", ("P0", "P1", "P2", "P3"))
        (seq_dir / "times.txt").write_text("".join(f"{0.1 * i:e}\n" for i in range(len(lefts))))
    return dst


def _write_p_calib(cam_to_cam: Path, out: Path, keys: tuple[str, ...]) -> None:
    """P0/P2 <- P_rect_02 and P1/P3 <- P_rect_03 of a calib_cam_to_cam file."""
    entries = dict(line.split(":", 1) for line in cam_to_cam.read_text().splitlines() if ":" in line)
    left, right = entries["P_rect_02"].strip(), entries["P_rect_03"].strip()
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("".join(f"{k}: {left if i % 2 == 0 else right}\n" for i, k in enumerate(keys)))


def file_bytes(root: Path) -> dict[str, bytes]:
    """Relative path -> bytes of every file under root."""
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
