"""Reading back the exact truth a synthetic root holds beside its KITTI files (`gt/`)."""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from labels.errors import FrameError

__all__ = ["load_truth"]


def load_truth(root: str | os.PathLike, frame_id: str) -> tuple[np.ndarray, np.ndarray]:
    """Exact truth of a synthetic frame: depth (H, W) float32 metres along the optical axis (inf =
    sky) and semantic (H, W) uint8 (0 road, 1 obstacle, 2 sky).  FrameError if missing."""
    root = Path(root)
    if not frame_id or "/" in frame_id or "\\" in frame_id or frame_id.startswith("."):
        raise FrameError(f"{frame_id!r}: not a file-name safe frame id")
    depth_path = root / "gt" / "depth" / f"{frame_id}.npy"
    sem_path = root / "gt" / "semantic" / f"{frame_id}.png"
    if not depth_path.is_file():
        raise FrameError(f"{depth_path}: no synthetic depth truth for frame {frame_id}")
    if not sem_path.is_file():
        raise FrameError(f"{sem_path}: no synthetic semantic truth for frame {frame_id}")
    try:
        depth = np.load(depth_path, allow_pickle=False)
    except (ValueError, OSError) as exc:
        raise FrameError(f"{depth_path}: cannot read depth truth ({exc})") from None
    semantic = cv2.imread(str(sem_path), cv2.IMREAD_UNCHANGED)
    if semantic is None or semantic.ndim != 2 or semantic.shape != depth.shape:
        raise FrameError(f"{sem_path}: unreadable or does not match depth {depth.shape}")
    return depth.astype(np.float32, copy=False), semantic.astype(np.uint8, copy=False)
