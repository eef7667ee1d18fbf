"""Per-frame quadtree checks of `qseg-pipeline verify`: pure functions over one frame's arrays.

Each check returns a list of `(dataset, message)` pairs, empty when the frame is sound, so the
caller can attach the shard and frame and go on: verify lists every problem, it never stops at
the first one.  The checks follow the quadtree contract (docs/CONTRACTS.md section 5).
"""

from __future__ import annotations

import numpy as np

from labels.classes import CLASSES
from labels.quadtree import IGNORE, MIXED, QuadtreeLevel, class_counts, decode_quadtree, level_counts
from pipeline.shards.layout import level_group

__all__ = ["check_node_values", "check_structure", "check_tiling", "check_decode", "check_counts"]

Found = list[tuple[str, str]]
LABEL_VALUES = np.array([0, 1, 2, 3, IGNORE])
NODE_VALUES = np.array([*(c.id for c in CLASSES), MIXED, IGNORE])


def _ds(level: int, name: str) -> str:
    return f"{level_group(level)}/{name}"


def check_node_values(levels: list[QuadtreeLevel], height: int, width: int) -> Found:
    """Coordinates inside the level grid `(H >> l, W >> l)`; values in {0..3, 4, 255}; no mixed
    node at Q0."""
    found: Found = []
    for lv in levels:
        gh, gw = height >> lv.level, width >> lv.level
        yx = lv.yx.astype(np.int64)
        outside = (yx[:, 0] < 0) | (yx[:, 0] >= gh) | (yx[:, 1] < 0) | (yx[:, 1] >= gw)
        if outside.any():
            r, c = yx[outside][0]
            found.append((_ds(lv.level, "yx"), f"{int(outside.sum())} node(s) outside the {gh}x{gw} grid, "
                                                f"e.g. [{r}, {c}]"))
        bad = ~np.isin(lv.value, NODE_VALUES)
        if bad.any():
            found.append((_ds(lv.level, "value"), f"value {int(lv.value[bad][0])} is not 0..3, 4 or 255"))
        if lv.level == 0 and (lv.value == MIXED).any():
            found.append((_ds(0, "value"), f"{int((lv.value == MIXED).sum())} mixed node(s) at Q0"))
    return found


def _row_major(yx: np.ndarray, gw: int) -> np.ndarray:
    return yx[:, 0].astype(np.int64) * gw + yx[:, 1]


def check_structure(levels: list[QuadtreeLevel], height: int, width: int) -> Found:
    """The coarsest level holds every cell of its grid and each finer level holds exactly the four
    children of the mixed nodes one level up, in row-major order."""
    found: Found = []
    top = levels[0]
    gh, gw = height >> top.level, width >> top.level
    if not np.array_equal(_row_major(top.yx, gw), np.arange(gh * gw)):
        found.append((_ds(top.level, "yx"), f"the coarsest level must hold all {gh}x{gw} cells in "
                                            f"row-major order, it holds {len(top)} node(s) that do not"))
    for parent, child in zip(levels[:-1], levels[1:]):
        mixed = parent.yx[parent.value == MIXED].astype(np.int64)
        kids = (2 * mixed[:, None, :] + np.array([[0, 0], [0, 1], [1, 0], [1, 1]])[None]).reshape(-1, 2)
        cw = width >> child.level
        want = np.sort(_row_major(kids, cw))
        have = _row_major(child.yx, cw)
        if not np.array_equal(np.sort(have), want):
            extra = int((~np.isin(have, want)).sum()) + len(have) - len(np.unique(have))
            missing = int((~np.isin(want, have)).sum())
            found.append((_ds(child.level, "yx"), f"{extra} node(s) not a child of a mixed Q{parent.level} node "
                                                  f"or repeated, {missing} child(ren) missing"))
        elif not np.array_equal(have, want):
            found.append((_ds(child.level, "yx"), "nodes are not in row-major order"))
    return found


def coverage(levels: list[QuadtreeLevel], height: int, width: int) -> np.ndarray:
    """`(H, W)` int32: how many leaves cover each pixel (1 everywhere in a sound tree)."""
    count = np.zeros((height, width), dtype=np.int32)
    for lv in levels:
        s = 1 << lv.level
        grid = np.zeros((height >> lv.level, width >> lv.level), dtype=np.int32)
        leaf = lv.yx[lv.value != MIXED].astype(np.int64)
        inside = (leaf[:, 0] >= 0) & (leaf[:, 0] < grid.shape[0]) & (leaf[:, 1] >= 0) & (leaf[:, 1] < grid.shape[1])
        np.add.at(grid, (leaf[inside, 0], leaf[inside, 1]), 1)
        count += np.repeat(np.repeat(grid, s, axis=0), s, axis=1)
    return count


def check_tiling(levels: list[QuadtreeLevel], height: int, width: int) -> Found:
    """The leaves of all levels cover every pixel exactly once: no gap, no overlap."""
    count = coverage(levels, height, width)
    over, gap = int((count > 1).sum()), int((count == 0).sum())
    if over or gap:
        return [("quadtree", f"leaves do not tile the image: {over} pixel(s) covered more than once "
                             f"(overlap), {gap} not covered (gap)")]
    return []


def check_decode(levels: list[QuadtreeLevel], label: np.ndarray) -> Found:
    """Values of the label map are 0..3 or 255, and the painted leaves equal it on valid pixels."""
    found: Found = []
    bad = ~np.isin(label, LABEL_VALUES)
    if bad.any():
        found.append(("label", f"{int(bad.sum())} pixel(s) with value {int(label[bad][0])} (allowed 0..3, 255)"))
    decoded = decode_quadtree(levels, *label.shape)
    valid = label != IGNORE
    wrong = valid & (decoded != label)
    if wrong.any():
        r, c = np.argwhere(wrong)[0]
        found.append(("quadtree", f"decodes differently from /label on {int(wrong.sum())} valid pixel(s), "
                                  f"e.g. row {r} col {c}: {int(decoded[r, c])} vs {int(label[r, c])}"))
    return found


def check_counts(levels: list[QuadtreeLevel], label: np.ndarray, class_count: np.ndarray,
                 nodes: np.ndarray, leaves: np.ndarray, leaf_area: np.ndarray) -> Found:
    """The per-frame count rows (what `stats` reads) agree with the map and the tree."""
    found: Found = []
    if not np.array_equal(class_count, class_counts(label)):
        found.append(("class_count", f"{class_count.tolist()} but /label counts {class_counts(label).tolist()}"))
    for name, stored, actual in zip(("level_nodes", "level_leaves", "level_leaf_area"),
                                    (nodes, leaves, leaf_area), level_counts(levels)):
        if not np.array_equal(stored, actual):
            found.append((name, f"{stored.tolist()} but the quadtree has {actual.tolist()}"))
    return found
