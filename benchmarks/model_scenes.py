"""Active sets for the model benchmark: quadtrees of synthetic road-scene label maps, and random
trees with a prescribed per-level leaf-area distribution (the paper's Table III, per encoder:
`pipeline.report.paper_figures.table3_leaf_area`).  Outputs are batched LevelTargets."""

from __future__ import annotations

from typing import Sequence

import numpy as np
import torch

from labels.quadtree import IGNORE, MIXED, compile_quadtree
from train.data import LevelTarget  # the model's target type, as train.data.collate builds it


def road_scene_labels(height: int, width: int, seed: int) -> np.ndarray:
    """(H, W) uint8 label map in the spirit of a KITTI frame: far background above the horizon, ground
    below, a few cars / poles / a facade whose class follows their distance, ragged edges, and some
    ignore pixels (no valid depth).  0 ground, 1 close, 2 middle, 3 far, 255 ignore."""
    rng = np.random.default_rng(seed)
    label = np.full((height, width), 3, np.uint8)
    horizon = int(height * rng.uniform(0.38, 0.48))
    label[horizon:] = 0
    rows = np.arange(height)[:, None]
    cols = np.arange(width)[None, :]
    # A facade along one side: middle far up, close near the camera.
    side = rng.integers(0, 2)
    edge = (width * rng.uniform(0.12, 0.25) * (1 + (rows - horizon).clip(0) / (height - horizon))).astype(int)
    facade = (cols < edge) if side == 0 else (cols >= width - edge)
    label[facade & (rows < horizon + (height - horizon) // 3)] = 2
    for _ in range(rng.integers(4, 8)):  # cars: the nearer (lower bottom edge), the bigger and closer
        bottom = int(rng.uniform(horizon + 4, height))
        near = (bottom - horizon) / (height - horizon)
        h, w = int(8 + 140 * near), int(16 + 330 * near)
        x0 = int(rng.uniform(0, width - w))
        cls = 1 if near > 0.45 else 2 if near > 0.15 else 3
        jitter = rng.integers(-3, 4, size=h)  # ragged outline, as depth-derived labels have
        for i, y in enumerate(range(max(bottom - h, 0), bottom)):
            label[y, max(x0 + jitter[i], 0):x0 + w + jitter[-1 - i]] = cls
    for _ in range(rng.integers(2, 5)):  # poles
        x, w = int(rng.uniform(0, width - 6)), int(rng.integers(2, 7))
        label[int(horizon * rng.uniform(0.2, 0.8)):int(rng.uniform(horizon, height)), x:x + w] = rng.integers(1, 3)
    label[rng.random((height, width)) < 0.03] = IGNORE
    return label


def tree_targets(label_maps: Sequence[np.ndarray], num_levels: int = 6) -> list[LevelTarget]:
    """Batched LevelTargets (coarse to fine) of labels.quadtree.compile_quadtree of each map."""
    per_frame = [compile_quadtree(lab, num_levels) for lab in label_maps]
    out = []
    for i in range(num_levels):
        coords, values = [], []
        for b, levels in enumerate(per_frame):
            yx = levels[i].yx.astype(np.int64)
            coords.append(np.concatenate([np.full((len(yx), 1), b, np.int64), yx], 1))
            values.append(levels[i].value.astype(np.int64))
        out.append(LevelTarget(per_frame[0][i].level, torch.from_numpy(np.concatenate(coords)),
                               torch.from_numpy(np.concatenate(values))))
    return out


def distribution_targets(height: int, width: int, leaf_area: Sequence[float], seed: int) -> list[LevelTarget]:
    """A random batch-1 tree whose leaves of level l cover leaf_area[i] of the image (coarse to fine).

    At each level the nodes that split are drawn at random among the level's nodes; the cost of a
    submanifold conv does not depend on where the sites are, only on how many there are."""
    if abs(sum(leaf_area) - 1.0) > 1e-6:
        raise ValueError(f"leaf areas {leaf_area} must sum to 1")
    rng = np.random.default_rng(seed)
    num_levels = len(leaf_area)
    top = num_levels - 1
    r, c = np.meshgrid(np.arange(height >> top), np.arange(width >> top), indexing="ij")
    yx = np.stack([r.reshape(-1), c.reshape(-1)], 1)
    remaining = 1.0  # image area not yet covered by a leaf
    out = []
    for i, level in enumerate(range(top, -1, -1)):
        remaining -= leaf_area[i]
        n_split = 0 if level == 0 else min(len(yx), int(round(remaining * height * width / 4 ** level)))
        split = np.zeros(len(yx), bool)
        split[rng.choice(len(yx), n_split, replace=False)] = True
        value = np.where(split, MIXED, rng.integers(0, 4, len(yx)))
        coords = np.concatenate([np.zeros((len(yx), 1), np.int64), yx], 1)
        out.append(LevelTarget(level, torch.from_numpy(coords), torch.from_numpy(value.astype(np.int64))))
        kids = (2 * yx[split][:, None, :] + np.array([[0, 0], [0, 1], [1, 0], [1, 1]])[None]).reshape(-1, 2)
        yx = kids[np.lexsort((kids[:, 1], kids[:, 0]))]
    return out


def level_stats(targets: Sequence[LevelTarget], height: int, width: int, batch: int = 1) -> dict:
    """Nodes per level and the leaf-area fraction per level (coarse to fine)."""
    nodes, area = [], []
    for t in targets:
        leaves = int((t.value != MIXED).sum())
        nodes.append(int(t.coords.shape[0]))
        area.append(leaves * 4 ** t.level / (height * width * batch))
    return {"nodes": nodes, "leaf_area": [round(a, 4) for a in area]}
