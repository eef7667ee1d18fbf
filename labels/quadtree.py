"""Quadtree compiler: a dense 4-class label map -> per-level node lists, and back.

A node at level l is a cell of 2**l x 2**l pixels.  The coarsest level Q(L-1) holds every cell
of its grid; level Q(l-1) holds the four children of every mixed node of Q(l); Q0 (single pixels)
never has a mixed node.  A node's value is its class when all valid pixels in it agree, MIXED (4)
when they do not, and IGNORE (255) when it has no valid pixel.  Ignore pixels never break purity.

Everything is vectorised: the per-cell min and max of the valid classes are built bottom-up by
reshaping the previous level into (h, 2, w, 2) blocks, so no Python loop runs over cells.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from labels.classes import CLASS_COLORS, CLASS_NAMES, CLOSE, FAR, GROUND, IGNORE, MIDDLE, MIXED, NUM_CLASSES
from labels.errors import LabelsError

# The class values (re-exported from labels.classes, the table's one home) and the compiler.
__all__ = [
    "GROUND", "CLOSE", "MIDDLE", "FAR", "MIXED", "IGNORE", "NUM_CLASSES", "CLASS_NAMES", "CLASS_COLORS",
    "QuadtreeError", "QuadtreeLevel", "quadtree_cell", "compile_quadtree", "decode_quadtree", "class_counts", "level_counts",
]


class QuadtreeError(LabelsError, ValueError):
    """A label map or a node list that does not fit the quadtree contract (message names the value)."""


@dataclass(frozen=True)
class QuadtreeLevel:
    """The nodes of one quadtree level.

    level: l (a node covers 2**l x 2**l pixels).  yx: (N, 2) int32 [row, col] in the level grid
    (H >> l, W >> l), row-major order.  value: (N,) uint8 in {0, 1, 2, 3, 4 mixed, 255 ignore leaf}.
    """

    level: int
    yx: np.ndarray
    value: np.ndarray

    def __post_init__(self) -> None:
        if self.yx.ndim != 2 or self.yx.shape[1] != 2 or self.value.shape != (self.yx.shape[0],):
            raise QuadtreeError(f"level {self.level}: yx {self.yx.shape} and value {self.value.shape} do not match")

    def __len__(self) -> int:
        return int(self.value.shape[0])


def quadtree_cell(num_levels: int) -> int:
    """Side in px of a top-level (Q(L-1)) cell, 2**(L-1): a label map's sides must be multiples of it."""
    return 1 << (num_levels - 1)


def _check_label(label: np.ndarray, num_levels: int) -> None:
    if num_levels < 1:
        raise QuadtreeError(f"num_levels must be >= 1, got {num_levels}")
    if label.ndim != 2 or label.dtype != np.uint8:
        raise QuadtreeError(f"label map must be (H, W) uint8, got {label.shape} {label.dtype}")
    cell = quadtree_cell(num_levels)
    h, w = label.shape
    if h == 0 or w == 0 or h % cell or w % cell:
        raise QuadtreeError(f"label map {w}x{h} is not a multiple of 2**(num_levels-1) = {cell} in both sides")
    bad = (label > FAR) & (label != IGNORE)
    if bad.any():
        raise QuadtreeError(f"label map holds value {int(label[bad][0])}; allowed are 0..3 and {IGNORE}")


def _pool(a: np.ndarray, reduce: np.ufunc) -> np.ndarray:
    """(h, w) -> (h/2, w/2): `reduce` (np.minimum / np.maximum) over each 2x2 block."""
    h, w = a.shape
    r = a.reshape(h // 2, 2, w // 2, 2)  # explicit pairs: much faster than ufunc.reduce over axes
    return reduce(reduce(r[:, 0, :, 0], r[:, 0, :, 1]), reduce(r[:, 1, :, 0], r[:, 1, :, 1]))


def _cell_values(label: np.ndarray, num_levels: int) -> list[np.ndarray]:
    """Per level l = 0..L-1 the (H >> l, W >> l) uint8 grid of cell values (class, MIXED or IGNORE)."""
    # lo: ignore is 255, so a plain min is the min over valid classes (255 only when all ignore).
    # hi: label + 1 wraps ignore to 0 and classes to 1..4, so a plain max is (max valid class) + 1,
    # or 0 when all ignore.  A cell is pure when lo == hi - 1, which also holds for all-ignore
    # cells (255 == 0 - 1 in uint8), whose value lo is then IGNORE.
    lo, hi = label, label + np.uint8(1)
    grids = [label]
    for _ in range(1, num_levels):
        lo, hi = _pool(lo, np.minimum), _pool(hi, np.maximum)
        grids.append(np.where(lo == hi - np.uint8(1), lo, np.uint8(MIXED)))
    return grids


def _children(yx: np.ndarray) -> np.ndarray:
    """(P, 2) int32 parent cells in row-major order -> (4P, 2) child cells in row-major order."""
    offsets = np.array([[0, 0], [0, 1], [1, 0], [1, 1]], dtype=np.int32)
    kids = (2 * yx[:, None, :] + offsets[None]).reshape(-1, 2)
    # The children of one parent row fill two child rows, interleaved; within each child row they
    # already come in column order, so a stable sort on the row alone restores row-major order
    # (int16 keys let numpy use its linear-time radix sort; grids are far below 32768 rows).
    order = np.argsort(kids[:, 0].astype(np.int16), kind="stable")
    return kids[order]


def compile_quadtree(label: np.ndarray, num_levels: int = 6) -> list[QuadtreeLevel]:
    """Compile a dense label map into quadtree levels, coarse to fine [Q(L-1), ..., Q0].

    label: (H, W) uint8, 0..3 classes and 255 ignore; H and W multiples of 2**(num_levels-1).
    Returns num_levels QuadtreeLevel objects; nodes within a level are in row-major order.
    """
    _check_label(label, num_levels)
    grids = _cell_values(label, num_levels)
    top = grids[-1]
    rows, cols = np.indices(top.shape, dtype=np.int32)
    yx = np.stack([rows.ravel(), cols.ravel()], axis=1)  # the coarsest level holds every cell
    levels = []
    for level in range(num_levels - 1, -1, -1):
        value = grids[level][yx[:, 0], yx[:, 1]]
        levels.append(QuadtreeLevel(level, yx, value))
        if level:
            yx = _children(yx[value == MIXED])
    return levels


def decode_quadtree(levels: list[QuadtreeLevel], height: int, width: int) -> np.ndarray:
    """Paint the leaves of `levels` into an (height, width) uint8 map (255 where no leaf covers a pixel).

    Equal to the compiled label map on every valid pixel; ignore pixels inside a pure cell get that
    cell's class.
    """
    out = np.full((height, width), IGNORE, dtype=np.uint8)
    for lv in levels:
        cell = 1 << lv.level
        gh, gw = height // cell, width // cell
        if gh * cell != height or gw * cell != width:
            raise QuadtreeError(f"image {width}x{height} is not a multiple of the level-{lv.level} cell {cell}")
        leaf = lv.value != MIXED
        yx = lv.yx[leaf].astype(np.int64)
        if yx.size and (yx[:, 0].max() >= gh or yx[:, 1].max() >= gw or yx.min() < 0):
            raise QuadtreeError(f"level {lv.level}: node outside the {gw}x{gh} grid")
        grid = np.full((gh, gw), MIXED, dtype=np.uint8)  # MIXED marks "no leaf of this level here"
        grid[yx[:, 0], yx[:, 1]] = lv.value[leaf]
        full = grid.repeat(cell, axis=0).repeat(cell, axis=1)
        painted = full != MIXED
        out[painted] = full[painted]
    return out


def class_counts(label: np.ndarray) -> np.ndarray:
    """(5,) int64: pixels of class 0, 1, 2, 3 and of ignore (the shards' `class_count` row)."""
    # Five comparisons on the uint8 map: ~10x faster than np.bincount, which first widens every
    # pixel to int64 (3 ms for a 1216x352 map, paid by the one process writing the shards).
    return np.array([np.count_nonzero(label == c) for c in (*range(NUM_CLASSES), IGNORE)], dtype=np.int64)


def level_counts(levels: list[QuadtreeLevel]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per level, coarse to fine: nodes (L,) int32, leaves (L,) int32, leaf area in pixels (L,) int64."""
    nodes = np.array([len(lv) for lv in levels], dtype=np.int32)
    leaves = np.array([int(np.count_nonzero(lv.value != MIXED)) for lv in levels], dtype=np.int32)
    area = np.array([int(leaves[j]) << (2 * lv.level) for j, lv in enumerate(levels)], dtype=np.int64)
    return nodes, leaves, area
