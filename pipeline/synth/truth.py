"""Reading back the exact truth a synthetic root holds beside its KITTI files (`gt/`)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from labels.errors import FrameError
from pipeline.synth.road import Road

__all__ = ["load_truth", "load_surface", "load_road"]


def _safe_id(frame_id: str) -> None:
    if not frame_id or "/" in frame_id or "\\" in frame_id or frame_id.startswith("."):
        raise FrameError(f"{frame_id!r}: not a file-name safe frame id")


def load_truth(root: str | os.PathLike, frame_id: str) -> tuple[np.ndarray, np.ndarray]:
    """Exact truth of a synthetic frame: depth (H, W) float32 metres along the optical axis (inf =
    sky) and semantic (H, W) uint8 (0 road, 1 obstacle, 2 sky).  FrameError if missing."""
    root = Path(root)
    _safe_id(frame_id)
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


def load_surface(root: str | os.PathLike, frame_id: str) -> np.ndarray:
    """A curved-road frame's terrain parts, (H, W) uint8 (render.SURFACE_NAMES: 1 lane, 2 flush
    strip or apron, 3 sidewalk, 4 kerb face, 0 not terrain).  FrameError if missing (a flat root
    has none)."""
    _safe_id(frame_id)
    path = Path(root) / "gt" / "surface" / f"{frame_id}.png"
    if not path.is_file():
        raise FrameError(f"{path}: no road surface truth for frame {frame_id} (only --road curved writes it)")
    surface = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if surface is None or surface.ndim != 2:
        raise FrameError(f"{path}: unreadable road surface truth")
    return surface.astype(np.uint8, copy=False)


def load_road(root: str | os.PathLike, frame_id: str) -> Road | None:
    """The frame's curved road as gt/synth.json records it, None for a flat-road frame.  FrameError
    if the file or the frame is missing or unreadable."""
    path = Path(root) / "gt" / "synth.json"
    try:
        frames = json.loads(path.read_text())["frames"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise FrameError(f"{path}: cannot read the synthetic scenes' record ({exc})") from None
    entry = next((f for f in frames if isinstance(f, dict) and f.get("frame_id") == frame_id), None)
    if entry is None:
        raise FrameError(f"{path}: no frame {frame_id}")
    if "road" not in entry:
        return None
    try:
        return Road(**entry["road"])
    except (TypeError, ValueError) as exc:
        raise FrameError(f"{path}: frame {frame_id}: bad road record ({exc})") from None
