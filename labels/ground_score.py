"""How well a label map's ground class (0) covers the road a person labelled, and only the road.

The ground class is meant to be where a car may drive.  KITTI's human semantic maps (Cityscapes ids:
7 road, 8 sidewalk, 9 parking, 22 terrain, 0 unlabelled) say where that is, independently of any
depth.  This module compares the two on one pixel grid, arrays in and counts out; finding and
cropping the human maps is `pipeline.inputs.semantics` and `pipeline.shard_tools.ground_score`.

Reference ("human road"): road + parking (7, 9) in a semantic map; class 1 of a road mask (1 road,
0 any other class, 255 not labelled).  A road mask knows no parking, sidewalk or terrain: its
parking strips, flush with the road, count as not road, so IoU and precision against it are
flagged (`HumanRoad.road_only`) and road recall is its score.

Which pixels are scored: those the human labelled (semantic id != 0, mask != 255) *and* the label
map gives a class (!= 255).  A pixel the label map leaves ignore is excluded from both sides: it is
neither ground nor not ground, and its human class counts nowhere; `GroundCounts.ignored` says how
many human-labelled pixels that took out.  On painted quadtree leaves (`labels.quadtree.
decode_quadtree`) a pure cell paints its ignore pixels, so far fewer are left out there.

    IoU        = |ground & road| / |ground | road|
    recall     = |ground & road| / |road|            (of the human road, the share labelled ground)
    precision  = |ground & road| / |ground|          (of our ground, the share that is human road)
    sidewalk   = |ground & sidewalk| / |sidewalk|    (of the human sidewalk, the share labelled ground)
    terrain    = |ground & terrain| / |terrain|
NaN where the denominator is 0 (no such pixels).
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

from labels.classes import GROUND, IGNORE
from labels.errors import LabelsError

__all__ = ["ROAD_IDS", "SIDEWALK_ID", "TERRAIN_ID", "UNLABELLED_ID", "MASK_ROAD", "MASK_UNLABELLED",
           "GroundScoreError", "HumanRoad", "GroundCounts", "human_road_from_semantic",
           "human_road_from_mask", "ground_counts", "mean_scores"]

# Cityscapes label ids, as KITTI's data_semantics stores them (uint8 PNG, one id per pixel).
ROAD_IDS = (7, 9)      # road, parking: where a car may drive
SIDEWALK_ID = 8
TERRAIN_ID = 22
UNLABELLED_ID = 0      # never scored
# A road mask: 1 road, 0 any other class, 255 not labelled (never scored).
MASK_ROAD = 1
MASK_UNLABELLED = 255


class GroundScoreError(LabelsError, ValueError):
    """Arrays that cannot be scored together (shapes, dtypes, values); the message names the cause."""


@dataclass(frozen=True)
class HumanRoad:
    """A human reference on one (H, W) pixel grid.

    road, labelled: (H, W) bool; sidewalk, terrain: (H, W) bool, or None for a road mask (which has
    no such class); road_only: True for a road mask (parking counts as not road there).
    """

    road: np.ndarray
    labelled: np.ndarray
    sidewalk: np.ndarray | None = None
    terrain: np.ndarray | None = None
    road_only: bool = False

    @property
    def shape(self) -> tuple[int, int]:
        return self.road.shape


def _check_map(array: np.ndarray, what: str) -> np.ndarray:
    array = np.asarray(array)
    if array.ndim != 2 or array.dtype != np.uint8:
        raise GroundScoreError(f"{what}: expected an (H, W) uint8 map, got {array.dtype} {array.shape}")
    return array


def human_road_from_semantic(semantic: np.ndarray) -> HumanRoad:
    """From an (H, W) uint8 map of Cityscapes ids: road = 7 | 9, labelled = id != 0."""
    semantic = _check_map(semantic, "semantic map")
    labelled = semantic != UNLABELLED_ID
    return HumanRoad(road=np.isin(semantic, ROAD_IDS), labelled=labelled,
                     sidewalk=semantic == SIDEWALK_ID, terrain=semantic == TERRAIN_ID)


def human_road_from_mask(mask: np.ndarray) -> HumanRoad:
    """From an (H, W) uint8 road mask (1 road, 0 other, 255 not labelled); other values are refused."""
    mask = _check_map(mask, "road mask")
    bad = (mask != 0) & (mask != MASK_ROAD) & (mask != MASK_UNLABELLED)
    if bad.any():
        raise GroundScoreError(f"road mask holds value {int(mask[bad][0])}; allowed are 0, {MASK_ROAD} "
                               f"and {MASK_UNLABELLED}")
    return HumanRoad(road=mask == MASK_ROAD, labelled=mask != MASK_UNLABELLED, road_only=True)


def _share(part: int, whole: int) -> float:
    return part / whole if whole else float("nan")


@dataclass(frozen=True)
class GroundCounts:
    """Pixel counts of one label map against one human reference (see the module docstring).

    ground_road: ground and road; ground_other: ground, not road; road_missed: road, not ground;
    sidewalk / terrain: scored pixels of that human class (0 for a road mask), *_ground: those
    labelled ground; scored: pixels scored; ignored: human-labelled pixels the label map leaves
    ignore (excluded); road_only: the reference is a road mask (IoU and precision flagged).
    """

    ground_road: int
    ground_other: int
    road_missed: int
    sidewalk: int
    sidewalk_ground: int
    terrain: int
    terrain_ground: int
    scored: int
    ignored: int
    road_only: bool = False

    @property
    def iou(self) -> float:
        return _share(self.ground_road, self.ground_road + self.ground_other + self.road_missed)

    @property
    def recall(self) -> float:
        return _share(self.ground_road, self.ground_road + self.road_missed)

    @property
    def precision(self) -> float:
        return _share(self.ground_road, self.ground_road + self.ground_other)

    @property
    def sidewalk_share(self) -> float:
        return _share(self.sidewalk_ground, self.sidewalk)

    @property
    def terrain_share(self) -> float:
        return _share(self.terrain_ground, self.terrain)

    @property
    def ignored_share(self) -> float:
        """Of the human-labelled pixels, the share left out because the label map is ignore there."""
        return _share(self.ignored, self.ignored + self.scored)

    def scores(self) -> dict[str, float]:
        return {"iou": self.iou, "recall": self.recall, "precision": self.precision,
                "sidewalk_as_ground": self.sidewalk_share, "terrain_as_ground": self.terrain_share,
                "ignored_share": self.ignored_share}

    def to_dict(self) -> dict:
        return {**self.scores(), "road_only": self.road_only,
                "counts": {f.name: getattr(self, f.name) for f in fields(self) if f.name != "road_only"}}


def ground_counts(label: np.ndarray, human: HumanRoad) -> GroundCounts:
    """Count label map `label` ((H, W) uint8: 0 ground, 1..3 obstacles, 255 ignore; any value other
    than 0 and 255 is 'not ground') against `human` on the same grid."""
    label = _check_map(label, "label map")
    if label.shape != human.shape:
        raise GroundScoreError(f"label map {label.shape[1]}x{label.shape[0]} and human map "
                               f"{human.shape[1]}x{human.shape[0]} differ in size")
    has_class = label != IGNORE
    scored = human.labelled & has_class
    ground = (label == GROUND) & scored
    road = human.road & scored

    def n(mask: np.ndarray) -> int:
        return int(np.count_nonzero(mask))

    def of(cls: np.ndarray | None) -> tuple[int, int]:
        return (0, 0) if cls is None else (n(cls & scored), n(cls & ground))

    sidewalk, sidewalk_ground = of(human.sidewalk)
    terrain, terrain_ground = of(human.terrain)
    ground_road = n(ground & road)
    return GroundCounts(ground_road=ground_road, ground_other=n(ground) - ground_road,
                        road_missed=n(road) - ground_road, sidewalk=sidewalk, sidewalk_ground=sidewalk_ground,
                        terrain=terrain, terrain_ground=terrain_ground, scored=n(scored),
                        ignored=n(human.labelled & ~has_class), road_only=human.road_only)


def _mean(values: list[float]) -> float:
    finite = [v for v in values if v == v]
    return sum(finite) / len(finite) if finite else float("nan")


def mean_scores(frames: list[GroundCounts]) -> dict[str, float]:
    """The mean over frames of each score in `GroundCounts.scores`, each frame weighing the same.

    IoU and precision average the frames scored on a semantic map only (against a road mask they are
    flagged); recall and ignored_share average every frame; the sidewalk / terrain shares the frames
    that have such pixels.  NaN where no frame qualifies.
    """
    out = {}
    for key in ("iou", "recall", "precision", "sidewalk_as_ground", "terrain_as_ground", "ignored_share"):
        use = [f for f in frames if not (f.road_only and key in ("iou", "precision"))]
        out[key] = _mean([f.scores()[key] for f in use])
    return out
