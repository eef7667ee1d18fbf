"""A labelling run's ground class scored against KITTI's human road labels, frame by frame.

For each frame of the run (its shards, listed in index.json) that has a human map
(`pipeline.inputs.semantics`: `training/semantic/<id>_10.png` or `training/road_mask/<id>_10.png`),
the map, which lies on the original left image, is brought onto the shard's pixel grid the way the
labels stage brought the image there (`labels.geometry.Geometry` from the frame's stored `crop`
and `orig_size`: the same crop, or the same nearest-neighbour resize), and scored twice with
`labels.ground_score.ground_counts`:

- on `/label`, the dense map the segmenter wrote (its ignore pixels left out of both sides), and
- on the painted quadtree leaves (`labels.quadtree.decode_quadtree`), what the network trains on.

The human pixels outside the crop are not scored (KITTI's 1242x375 -> 1216x352 drops the top 23
rows, sky mostly, and 13 columns at each side).  `render_plot` draws image / human road / our ground.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from labels.geometry import Geometry
from labels.ground_score import (GroundCounts, HumanRoad, ground_counts, human_road_from_mask,
                                 human_road_from_semantic, mean_scores)
from labels.classes import GROUND, IGNORE
from labels.quadtree import decode_quadtree
from pipeline.base.draw import tile, titled
from pipeline.base.errors import PipelineError
from pipeline.inputs.semantics import (ROAD_MASK_DIR, HumanMap, check_semantics_root, find_human_map,
                                       read_human_map)
from pipeline.shards.store import ShardReader, read_index

__all__ = ["GroundScoreRunError", "FrameGroundScore", "RunGroundScore", "stored_geometry", "human_on_grid",
           "score_runs", "render_plot", "PLOT_MAX_FRAMES"]

PLOT_MAX_FRAMES = 16  # rows of the --plot picture (one 1216x352 KITTI row is ~3.7k x 0.4k px)


class GroundScoreRunError(PipelineError, ValueError):
    """A run frame that cannot be scored (unreadable stored data, an inconsistent crop); names it."""


@dataclass(frozen=True)
class FrameGroundScore:
    """One frame: its id, where it is stored (shard, row), its human map (file, kind), and the
    counts on /label and on the leaves."""

    frame_id: str
    shard: Path
    row: int
    human: HumanMap
    pixels: GroundCounts
    leaves: GroundCounts

    def to_dict(self) -> dict[str, Any]:
        return {"frame_id": self.frame_id, "shard": str(self.shard), "row": self.row,
                "reference": str(self.human.path), "reference_kind": self.human.kind,
                "iou_flagged": self.pixels.road_only, "pixels": self.pixels.to_dict(),
                "leaves": self.leaves.to_dict()}


@dataclass(frozen=True)
class RunGroundScore:
    """Every scored frame of one or more runs (in frame id order) and the frames without a human map."""

    runs: list[Path]
    semantics: Path
    frames: list[FrameGroundScore]
    unmatched: list[str] = field(default_factory=list)

    def mean(self, view: str) -> dict[str, float]:
        """`labels.ground_score.mean_scores` over the frames, view "pixels" or "leaves"."""
        return mean_scores([getattr(f, view) for f in self.frames])

    def to_dict(self) -> dict[str, Any]:
        return _json_safe({"runs": [str(r) for r in self.runs], "semantics": str(self.semantics),
                           "frames_scored": len(self.frames), "frames_without_human_map": self.unmatched,
                           "frames": [f.to_dict() for f in self.frames],
                           "mean": {"pixels": self.mean("pixels"), "leaves": self.mean("leaves"),
                                    "iou_frames": sum(not f.pixels.road_only for f in self.frames)}})


def _json_safe(value: Any) -> Any:
    """NaN -> None, recursively, so that --json is strict JSON (NaN: no such pixels)."""
    if isinstance(value, float) and math.isnan(value):
        return None
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_json_safe(v) for v in value]
    return value


def stored_geometry(meta: dict[str, Any], shape: tuple[int, int]) -> Geometry:
    """The labels stage's Geometry of a stored frame: its `crop` and `orig_size` (read_meta) and
    its (H, W) map shape; a crop window of another size than the map means the frame was resized."""
    x0, y0, w, h = (int(v) for v in meta["crop"])
    ow, oh = (int(v) for v in meta["orig_size"])
    height, width = shape
    if not (0 <= x0 and 0 <= y0 and x0 + w <= ow and y0 + h <= oh and w > 0 and h > 0):
        raise GroundScoreRunError(f"frame {meta['frame_id']}: stored crop {(x0, y0, w, h)} does not fit "
                                  f"its {ow}x{oh} image")
    return Geometry(ow, oh, (x0, y0, w, h), width, height, resized=(w, h) != (width, height))


def human_on_grid(full: np.ndarray, kind: str, geometry: Geometry) -> HumanRoad:
    """The (H0, W0) human map of `kind`, cropped or resized onto the shard grid, as a HumanRoad."""
    on_grid = geometry.per_pixel(full)
    return human_road_from_mask(on_grid) if kind == ROAD_MASK_DIR else human_road_from_semantic(on_grid)


def _frames(runs: list[Path]) -> list[tuple[str, Path, int]]:
    """(frame id, shard, row) of every frame in the runs' indexes, in frame id order; a frame id in
    two runs is refused (which of the two would be scored?)."""
    rows: dict[str, tuple[Path, int]] = {}
    for run in runs:
        for entry in read_index(run)["shards"]:
            path = run / entry["file"]
            with ShardReader(path) as reader:
                for i, fid in enumerate(reader.frame_ids):
                    if fid in rows:
                        raise GroundScoreRunError(f"frame {fid} is in both {rows[fid][0]} and {path}: "
                                                  "score the two runs separately")
                    rows[fid] = (path, i)
    return [(fid, *rows[fid]) for fid in sorted(rows)]


def _score_frame(reader: ShardReader, row: int, frame_id: str, human: HumanMap) -> FrameGroundScore:
    try:
        meta, label, levels = reader.read_meta(row), reader.read_label(row), reader.read_levels(row)
    except OSError as err:  # a damaged stored chunk (fletcher32 / gzip)
        raise GroundScoreRunError(f"{reader.path}: frame {frame_id}: stored data unreadable "
                                  f"({str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__}); "
                                  f"`qseg-pipeline verify {reader.path}` lists every damaged frame") from None
    geometry = stored_geometry(meta, label.shape)
    reference = human_on_grid(read_human_map(human, (geometry.orig_width, geometry.orig_height)), human.kind,
                              geometry)
    leaves = decode_quadtree(levels, *label.shape)
    return FrameGroundScore(frame_id, reader.path, row, human, ground_counts(label, reference),
                            ground_counts(leaves, reference))


def score_runs(runs: list[str | os.PathLike], semantics: str | os.PathLike,
               split: str | None = None) -> RunGroundScore:
    """Score every frame of the run folders `runs` (shards + index.json each) that has a human map
    under `semantics` (a data_semantics root); frames of another split than `split` (if given) are
    skipped, frames without a map listed in `unmatched`.  SemanticsError / ShardError /
    GroundScoreRunError name the file or frame."""
    runs, root = [Path(r) for r in runs], check_semantics_root(semantics)
    scored, unmatched = [], []
    readers: dict[Path, ShardReader] = {}
    try:
        for frame_id, path, row in _frames(runs):
            reader = readers.setdefault(path, ShardReader(path))
            if split is not None and reader.read_meta(row)["split"] != split:
                continue
            human = find_human_map(root, frame_id)
            if human is None:
                unmatched.append(frame_id)
                continue
            scored.append(_score_frame(reader, row, frame_id, human))
    finally:
        for reader in readers.values():
            reader.close()
    return RunGroundScore(runs, root, scored, unmatched)


# -- the picture ------------------------------------------------------------------------------------

# Not class colours (labels.classes): these mark agreement, not classes.
_ROAD_RGB = np.array((200, 60, 200), np.uint8)        # human road (+ parking)
_SIDEWALK_RGB = np.array((60, 160, 255), np.uint8)    # human sidewalk
_TERRAIN_RGB = np.array((150, 110, 40), np.uint8)     # human terrain
_HIT_RGB = np.array((40, 220, 90), np.uint8)          # ground on human road
_FALSE_RGB = np.array((255, 70, 30), np.uint8)        # ground on anything else
_MISSED_RGB = np.array((40, 90, 255), np.uint8)       # human road not labelled ground
_ALPHA = 0.55


def _overlay(image: np.ndarray, masks: list[tuple[np.ndarray, np.ndarray]], dim: np.ndarray) -> np.ndarray:
    out = image.astype(np.float32)
    out[dim] *= 0.35  # not scored: human unlabelled, or our ignore
    for mask, rgb in masks:
        out[mask] = (1 - _ALPHA) * out[mask] + _ALPHA * rgb
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def _frame_panels(reader: ShardReader, row: int, score: FrameGroundScore) -> list[np.ndarray]:
    image, levels, meta = reader.read_image(row), reader.read_levels(row), reader.read_meta(row)
    geometry = stored_geometry(meta, image.shape[:2])
    human = human_on_grid(read_human_map(score.human, (geometry.orig_width, geometry.orig_height)),
                          score.human.kind, geometry)
    leaves = decode_quadtree(levels, *image.shape[:2])
    scored = human.labelled & (leaves != IGNORE)
    ground = (leaves == GROUND) & scored
    classes = [(human.road, _ROAD_RGB)]
    classes += [(m, rgb) for m, rgb in ((human.sidewalk, _SIDEWALK_RGB), (human.terrain, _TERRAIN_RGB)) if m is not None]
    ours = [(ground & human.road, _HIT_RGB), (ground & ~human.road, _FALSE_RGB), (scored & human.road & ~ground, _MISSED_RGB)]
    s = score.leaves
    flag = " (road mask: IoU flagged)" if s.road_only else ""
    return [titled(image, f"{score.frame_id}"),
            titled(_overlay(image, classes, ~human.labelled), "human: road+parking / sidewalk / terrain"),
            titled(_overlay(image, ours, ~scored),
                   f"ground on leaves: IoU {s.iou:.3f}{flag}, recall {s.recall:.3f}, precision {s.precision:.3f}")]


def render_plot(result: RunGroundScore, max_frames: int = PLOT_MAX_FRAMES) -> np.ndarray:
    """(H, W, 3) uint8 RGB: per scored frame (the first `max_frames`) the image, the human road
    (magenta; sidewalk blue, terrain brown) and our ground on the painted leaves (green on the
    human road, red elsewhere, blue: human road we did not call ground); dimmed: not scored."""
    panels = []
    readers: dict[Path, ShardReader] = {}
    try:
        for score in result.frames[:max_frames]:
            panels += _frame_panels(readers.setdefault(score.shard, ShardReader(score.shard)), score.row, score)
    finally:
        for reader in readers.values():
            reader.close()
    return tile(panels, cols=3)
