"""Agreement between two labellings of the same frames (e.g. SGBM or stereonet labels against `gt` labels).

This is how label noise is measured: the maps made from one depth backend (A, scored) against the
maps made from exact or GT disparity (B, reference), twice:

- on the pixels of `/label` (the dense 4-class map the segmenter wrote), and
- on the painted quadtree leaves (`/levels` decoded to a map), which is what the quadtree network is
  trained on: a pure cell paints its ignore pixels with its class, so the two views differ.

Per class it reports IoU and coverage: of the pixels B gives class c, the share A gives any class
(A's ignore counts against it), which is what a backend with holes (SGBM) loses.

Frames are paired by frame id; a frame present in only one of the two runs is counted and left
out.  Runs labelled from different manifests are flagged (`same_manifest`), and a pair whose stored
images differ is refused: same id, different pictures means the runs came from different data.
"""

from __future__ import annotations

import os
from typing import Any
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from labels.metrics import CLASS_NAMES, confusion_matrix, confusion_percent_by_row, iou_per_class, mean_iou
from labels.quadtree import decode_quadtree
from pipeline.base.errors import PipelineError
from pipeline.shards.store import ShardReader, read_index

__all__ = ["ClassAgreement", "Agreement", "CompareError", "compare_label_dirs", "frame_confusions"]

NUM = len(CLASS_NAMES)


class CompareError(PipelineError, ValueError):
    """Two runs that cannot be compared (sizes or images differ for a frame id); names the frame."""


@dataclass(frozen=True)
class ClassAgreement:
    """Agreement on one view (pixels or painted leaves) from its confusion matrix.

    confusion: (5, 4) int64 [A class or 'other' (A ignore), B class] over the pixels B labels.
    """

    confusion: np.ndarray

    @property
    def iou(self) -> dict[str, float]:
        return dict(zip(CLASS_NAMES, map(float, iou_per_class(self.confusion))))

    @property
    def miou(self) -> float:
        return mean_iou(self.confusion)

    @property
    def coverage(self) -> float:
        """Fraction of B's labelled pixels that A labels with any class."""
        total = self.confusion.sum()
        return float(self.confusion[:NUM].sum() / total) if total else float("nan")

    @property
    def coverage_per_class(self) -> dict[str, float]:
        """Per B class c: the fraction of B's c pixels that A labels with any class (NaN: B has none)."""
        per_ref = self.confusion.sum(axis=0).astype(np.float64)
        labelled = self.confusion[:NUM].sum(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            cov = np.where(per_ref > 0, labelled / np.where(per_ref > 0, per_ref, 1), np.nan)
        return dict(zip(CLASS_NAMES, map(float, cov)))

    def to_dict(self) -> dict:
        return {"iou": self.iou, "miou": self.miou, "coverage": self.coverage,
                "coverage_per_class": self.coverage_per_class, "confusion": self.confusion.tolist(),
                "confusion_percent_by_row": np.round(confusion_percent_by_row(self.confusion), 3).tolist()}


@dataclass(frozen=True)
class Agreement:
    """Labelling A (scored) against labelling B (reference) over the frames both hold.

    pixels: on `/label`; leaves: on the painted quadtree leaves.  manifest_hashes: (A's, B's) as
    recorded in their index.json.  The top-level iou / miou / coverage are the pixel view's.
    """

    frames: int
    only_in_a: int
    only_in_b: int
    pixels: ClassAgreement
    leaves: ClassAgreement
    manifest_hashes: tuple[str | None, str | None] = (None, None)

    @property
    def same_manifest(self) -> bool:
        return self.manifest_hashes[0] == self.manifest_hashes[1]

    @property
    def confusion(self) -> np.ndarray:
        return self.pixels.confusion

    @property
    def iou(self) -> dict[str, float]:
        return self.pixels.iou

    @property
    def miou(self) -> float:
        return self.pixels.miou

    @property
    def coverage(self) -> float:
        return self.pixels.coverage

    def to_dict(self) -> dict:
        return {"frames": self.frames, "only_in_a": self.only_in_a, "only_in_b": self.only_in_b,
                "manifest_hash_a": self.manifest_hashes[0], "manifest_hash_b": self.manifest_hashes[1],
                "same_manifest": self.same_manifest,
                **self.pixels.to_dict(), "leaves": self.leaves.to_dict()}


def _frame_locations(directory: Path, index: dict) -> dict[str, tuple[Path, int]]:
    """frame id -> (shard path, row) over the shards listed in the run's index."""
    locations: dict[str, tuple[Path, int]] = {}
    for entry in index["shards"]:
        path = directory / entry["file"]
        with ShardReader(path) as reader:
            for row, frame_id in enumerate(reader.frame_ids):
                locations[frame_id] = (path, row)
    return locations


def _read(reader: ShardReader, what: str, i: int, frame_id: str) -> Any:
    """`reader.read_<what>(i)`; a damaged stored chunk (fletcher32 or gzip fails: h5py's OSError
    "filter returned failure") becomes one CompareError naming the shard, frame and dataset."""
    try:
        return getattr(reader, f"read_{what}")(i)
    except OSError as err:
        cause = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        if "filter returned failure" in cause or "checksum" in cause.lower():
            cause = "the fletcher32 checksum or the gzip stream fails: its stored bytes changed"
        raise CompareError(f"{reader.path}: frame {frame_id}: /{what} unreadable ({cause}); "
                           f"`qseg-pipeline verify {reader.path}` lists every damaged frame") from None


def frame_confusions(a: ShardReader, ia: int, b: ShardReader, ib: int, frame_id: str) -> tuple[np.ndarray, np.ndarray]:
    """(pixel confusion, painted-leaf confusion) of frame `frame_id`, row ia of A against row ib of B."""
    la, lb = _read(a, "label", ia, frame_id), _read(b, "label", ib, frame_id)
    if la.shape != lb.shape:
        raise CompareError(f"frame {frame_id}: label maps differ in size {la.shape} vs {lb.shape}")
    if not np.array_equal(_read(a, "image", ia, frame_id), _read(b, "image", ib, frame_id)):
        raise CompareError(f"frame {frame_id}: the stored images differ between {a.path} and {b.path} "
                           "(the runs were labelled from different data)")
    h, w = la.shape
    pa = decode_quadtree(_read(a, "levels", ia, frame_id), h, w)
    pb = decode_quadtree(_read(b, "levels", ib, frame_id), h, w)
    # A's ignore pixels fall in the 'other' row (confusion_matrix maps 255 there): missing labels cost.
    return confusion_matrix(la, lb), confusion_matrix(pa, pb)


def compare_label_dirs(a_dir: str | os.PathLike, b_dir: str | os.PathLike,
                       split: str | None = None) -> Agreement:
    """Score the maps of shard directory A against those of B, frame by frame, on pixels and leaves.

    split: only frames of that split (as stored in B), or all frames when None.
    Raises CompareError naming the frame when a pair's sizes or images differ.
    """
    a_dir, b_dir = Path(a_dir), Path(b_dir)
    a_index, b_index = read_index(a_dir), read_index(b_dir)
    a_loc, b_loc = _frame_locations(a_dir, a_index), _frame_locations(b_dir, b_index)
    shared = sorted(set(a_loc) & set(b_loc))
    readers: dict[Path, ShardReader] = {}
    pixels = np.zeros((NUM + 1, NUM), dtype=np.int64)
    leaves = np.zeros_like(pixels)
    used = 0
    try:
        for frame_id in shared:
            (pa, ia), (pb, ib) = a_loc[frame_id], b_loc[frame_id]
            ra = readers.setdefault(pa, ShardReader(pa))
            rb = readers.setdefault(pb, ShardReader(pb))
            if split is not None and rb.read_meta(ib)["split"] != split:
                continue
            cp, cl = frame_confusions(ra, ia, rb, ib, frame_id)
            pixels += cp
            leaves += cl
            used += 1
    finally:
        for reader in readers.values():
            reader.close()
    return Agreement(used, len(set(a_loc) - set(b_loc)), len(set(b_loc) - set(a_loc)),
                     ClassAgreement(pixels), ClassAgreement(leaves),
                     (a_index.get("manifest_hash"), b_index.get("manifest_hash")))

