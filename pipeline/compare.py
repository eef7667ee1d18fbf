"""Agreement between two labellings of the same frames (e.g. stereonet labels against `gt` labels).

This is how the demo measures label noise: the self-supervised reference maps, scored as if they
were a prediction, against the maps made from the scenes' exact disparity.  Frames are matched by
frame id; a frame present in only one of the two runs is counted and left out.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labels.quadtree import IGNORE
from pipeline.shards import ShardReader, read_index
from train.metrics import CLASS_NAMES, confusion_matrix, confusion_percent_by_row, iou_per_class, mean_iou

__all__ = ["Agreement", "compare_label_dirs"]


@dataclass(frozen=True)
class Agreement:
    """Pixel agreement of labelling A (scored) with labelling B (reference) over the shared frames.

    confusion: (5, 4) int64 [A class or 'other' (A ignore), B class] over pixels B labels.
    coverage: fraction of B's valid pixels that A labels too (A's ignore is 'other').
    """

    frames: int
    only_in_a: int
    only_in_b: int
    confusion: np.ndarray

    @property
    def iou(self) -> dict[str, float]:
        return dict(zip(CLASS_NAMES, map(float, iou_per_class(self.confusion))))

    @property
    def miou(self) -> float:
        return mean_iou(self.confusion)

    @property
    def coverage(self) -> float:
        total = self.confusion.sum()
        return float(self.confusion[: len(CLASS_NAMES)].sum() / total) if total else float("nan")

    def to_dict(self) -> dict:
        return {
            "frames": self.frames, "only_in_a": self.only_in_a, "only_in_b": self.only_in_b,
            "iou": self.iou, "miou": self.miou, "coverage": self.coverage,
            "confusion": self.confusion.tolist(),
            "confusion_percent_by_row": np.round(confusion_percent_by_row(self.confusion), 3).tolist(),
        }


def _frame_locations(directory: Path) -> dict[str, tuple[Path, int]]:
    """frame id -> (shard path, row) over the shards listed in DIR/index.json."""
    index = read_index(directory)
    locations: dict[str, tuple[Path, int]] = {}
    for entry in index["shards"]:
        path = directory / entry["file"]
        with ShardReader(path) as reader:
            for row, frame_id in enumerate(reader.frame_ids):
                locations[frame_id] = (path, row)
    return locations


def compare_label_dirs(a_dir: str | os.PathLike, b_dir: str | os.PathLike,
                       split: str | None = None) -> Agreement:
    """Score the dense maps of shard directory A against those of B, frame by frame.

    split: only frames of that split (as stored in B), or all frames when None.
    Both runs must share the image size (same crop); a mismatch raises ValueError naming the frame.
    """
    a_loc, b_loc = _frame_locations(Path(a_dir)), _frame_locations(Path(b_dir))
    shared = sorted(set(a_loc) & set(b_loc))
    readers: dict[Path, ShardReader] = {}
    confusion = np.zeros((len(CLASS_NAMES) + 1, len(CLASS_NAMES)), dtype=np.int64)
    used = 0
    try:
        for frame_id in shared:
            (pa, ia), (pb, ib) = a_loc[frame_id], b_loc[frame_id]
            ra = readers.setdefault(pa, ShardReader(pa))
            rb = readers.setdefault(pb, ShardReader(pb))
            if split is not None and rb.read_meta(ib)["split"] != split:
                continue
            la, lb = ra.read_label(ia), rb.read_label(ib)
            if la.shape != lb.shape:
                raise ValueError(f"frame {frame_id}: label maps differ in size {la.shape} vs {lb.shape}")
            # A's ignore pixels fall in the 'other' row: missing labels cost agreement.
            confusion += confusion_matrix(np.where(la == IGNORE, 255, la), lb)
            used += 1
    finally:
        for reader in readers.values():
            reader.close()
    return Agreement(used, len(set(a_loc) - set(b_loc)), len(set(b_loc) - set(a_loc)), confusion)
