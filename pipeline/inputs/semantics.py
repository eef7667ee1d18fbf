"""KITTI's human semantic labels in the data_semantics layout, found for the frames of a labelling run.

    <root>/training/semantic/<6 digits>_10.png   (H, W) uint8 Cityscapes ids (7 road, 8 sidewalk, 9 parking,
                                                  22 terrain, 0 unlabelled, ...)
    <root>/training/road_mask/<6 digits>_10.png  (H, W) uint8: 1 road, 0 any other class, 255 not labelled

data_semantics labels the 200 training frames of Stereo 2015 with the same ids, pixel for pixel on
the left image `image_2/<id>_10.png`; `pipeline.inputs.kitti` names such a frame
`stereo2015_<subset>_<id>`, which is how a run's frame finds its map.  A frame with both files is
scored on the semantic map (it knows parking, sidewalk and terrain).  What the ids mean for the
ground class: `labels.ground_score`.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from labels.errors import FrameError
from labels.geometry import image_size_problem
from pipeline.base.errors import PipelineError
from pipeline.base.pngio import png_size

__all__ = ["SEMANTIC_DIR", "ROAD_MASK_DIR", "SUBSETS", "SemanticsError", "HumanMap", "check_semantics_root",
           "kitti2015_id", "find_human_map", "read_human_map"]

SEMANTIC_DIR = "semantic"
ROAD_MASK_DIR = "road_mask"
SUBSETS = ("training", "testing")
# The frame ids pipeline.inputs.kitti gives stereo 2015 frames (`<layout>_<subset>_<6 digits>`).
_STEREO2015_ID = re.compile(r"^stereo2015_(training|testing)_(\d{6})$")


class SemanticsError(PipelineError, ValueError):
    """A semantic folder or map that cannot be used (missing, wrong layout, size or dtype); names the file."""


@dataclass(frozen=True)
class HumanMap:
    """One frame's human map: its file and kind ("semantic": Cityscapes ids; "road_mask": 1/0/255)."""

    path: Path
    kind: str


def check_semantics_root(root: str | os.PathLike) -> Path:
    """`root` as a Path if it holds <subset>/semantic or <subset>/road_mask; else SemanticsError."""
    root = Path(root)
    if not root.is_dir():
        raise SemanticsError(f"{root}: no such folder (want a KITTI data_semantics root holding "
                             f"training/{SEMANTIC_DIR}/ or training/{ROAD_MASK_DIR}/)")
    if not any((root / s / d).is_dir() for s in SUBSETS for d in (SEMANTIC_DIR, ROAD_MASK_DIR)):
        raise SemanticsError(f"{root}: holds no training/{SEMANTIC_DIR}/ or training/{ROAD_MASK_DIR}/ folder "
                             "(KITTI data_semantics layout: training/semantic/<id>_10.png)")
    return root


def kitti2015_id(frame_id: str) -> tuple[str, str] | None:
    """(subset, 6-digit id) of a stereo 2015 frame id (`stereo2015_training_000005`), else None."""
    match = _STEREO2015_ID.match(frame_id)
    return (match.group(1), match.group(2)) if match else None


def find_human_map(root: Path, frame_id: str) -> HumanMap | None:
    """The semantic map (preferred) or road mask of run frame `frame_id` under `root`, or None."""
    parsed = kitti2015_id(frame_id)
    if parsed is None:
        return None
    subset, idx = parsed
    for folder in (SEMANTIC_DIR, ROAD_MASK_DIR):
        path = root / subset / folder / f"{idx}_10.png"
        if path.is_file():
            return HumanMap(path, folder)
    return None


def read_human_map(human: HumanMap, size: tuple[int, int]) -> np.ndarray:
    """(H, W) uint8 map of `human`, checked to be `size` = (W, H), the frame's original image size."""
    try:
        width, height = png_size(human.path)
    except FrameError as err:
        raise SemanticsError(str(err)) from None
    problem = image_size_problem(width, height)
    if problem:
        raise SemanticsError(f"{human.path}: its header says {problem}; not decoded")
    if (width, height) != tuple(size):
        raise SemanticsError(f"{human.path}: {width}x{height} px, but its frame was labelled from a "
                             f"{size[0]}x{size[1]} image (a map must lie pixel for pixel on the left image)")
    array = cv2.imread(str(human.path), cv2.IMREAD_UNCHANGED)
    if array is None:
        raise SemanticsError(f"{human.path}: cannot decode PNG")
    if array.ndim != 2 or array.dtype != np.uint8:
        raise SemanticsError(f"{human.path}: expected a single-channel uint8 PNG of class ids, got "
                             f"{array.dtype} with {1 if array.ndim == 2 else array.shape[2]} channels")
    return array
