"""The class table: every value a label map or a quadtree node can hold, with its name and colour.

This is the one place these are written; every label map, quadtree, shard attribute
(`class_names`, `class_colors`), metric, picture and report reads them from here.

    id   name     RGB colour        meaning
    0    ground   (128, 128, 128)   drivable surface: within the tolerance of the fitted road plane
    1    close    (255, 0, 0)       obstacle nearer than LabelConfig.close_max
    2    middle   (255, 255, 0)     obstacle up to LabelConfig.middle_max
    3    far      (0, 200, 0)       obstacle beyond that (or too far to resolve)
    4    mixed    (255, 255, 255)   a quadtree node whose pixels disagree (never a pixel label)
    255  ignore   (0, 0, 0)         no valid depth (never scored)

The colours are the paper's (Braun et al., figs. 1-2).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["LabelClass", "CLASSES", "GROUND", "CLOSE", "MIDDLE", "FAR", "MIXED", "IGNORE", "NUM_CLASSES",
           "CLASS_NAMES", "CLASS_COLORS", "MIXED_COLOR", "IGNORE_COLOR"]


@dataclass(frozen=True)
class LabelClass:
    """One leaf class: its id in the label maps, its name, its RGB colour in pictures."""

    id: int
    name: str
    rgb: tuple[int, int, int]


CLASSES = (
    LabelClass(0, "ground", (128, 128, 128)),
    LabelClass(1, "close", (255, 0, 0)),
    LabelClass(2, "middle", (255, 255, 0)),
    LabelClass(3, "far", (0, 200, 0)),
)
GROUND, CLOSE, MIDDLE, FAR = (c.id for c in CLASSES)
NUM_CLASSES = len(CLASSES)
MIXED = 4      # a quadtree node whose valid pixels disagree
IGNORE = 255   # no valid depth: a pixel (or a node with no valid pixel) that is never scored
MIXED_COLOR = (255, 255, 255)
IGNORE_COLOR = (0, 0, 0)

# The lists the shards store as JSON attributes (lists, so the attribute bytes stay as they were).
CLASS_NAMES = [c.name for c in CLASSES]
CLASS_COLORS = [list(c.rgb) for c in CLASSES]
