"""Test helpers for the model tests: quadtree targets built straight from label maps.

The cell values are an independent re-statement of the quadtree format (CONTRACTS section 5) so the
model tests do not depend on labels/quadtree.py; the container is the model's own `train.data.LevelTarget`
(a copy could drift from what the model takes).
"""

from __future__ import annotations

import numpy as np
import torch

from train.data import LevelTarget

__all__ = ["MIXED", "IGNORE", "LevelTarget", "level_values", "quadtree_targets", "all_mixed_targets", "blob_labels"]

MIXED, IGNORE = 4, 255


def level_values(label: np.ndarray, level: int) -> np.ndarray:
    """(H >> l, W >> l) uint8 value of every cell: class if pure (ignore pixels aside), 4 mixed, 255 empty."""
    s = 1 << level
    h, w = label.shape
    blocks = label.reshape(h // s, s, w // s, s).transpose(0, 2, 1, 3).reshape(h // s, w // s, s * s)
    valid = blocks != IGNORE
    lo = np.where(valid, blocks, 254).min(-1)
    hi = np.where(valid, blocks, 0).max(-1)
    out = np.where(lo == hi, lo, MIXED).astype(np.uint8)
    out[~valid.any(-1)] = IGNORE
    return out


def quadtree_targets(labels: np.ndarray, num_levels: int = 6) -> list[LevelTarget]:
    """labels (B, H, W) uint8 -> LevelTarget per level, coarse to fine, row-major per frame."""
    out = []
    active = None  # (B, h, w) bool of the cells active at the current level
    for level in range(num_levels - 1, -1, -1):
        values = np.stack([level_values(lab, level) for lab in labels])
        if active is None:
            active = np.ones(values.shape, bool)
        b, r, c = np.nonzero(active)
        coords = torch.from_numpy(np.stack([b, r, c], 1).astype(np.int64))
        out.append(LevelTarget(level, coords, torch.from_numpy(values[b, r, c].astype(np.int64))))
        mixed = active & (values == MIXED)
        active = mixed.repeat(2, 1).repeat(2, 2)
    return out


def blob_labels(batch: int, height: int, width: int, seed: int = 0, ignore_frac: float = 0.02) -> np.ndarray:
    """(B, H, W) uint8 piecewise-constant label maps (a few rectangles over a ground band) with some ignore."""
    rng = np.random.default_rng(seed)
    labels = np.zeros((batch, height, width), np.uint8)
    for i in range(batch):
        labels[i, : height // 2] = 3
        for _ in range(4):
            y0, x0 = rng.integers(0, height - 8), rng.integers(0, width - 8)
            hh, ww = rng.integers(4, max(5, height // 2)), rng.integers(4, max(5, width // 3))
            labels[i, y0:y0 + hh, x0:x0 + ww] = rng.integers(1, 4)
        labels[i][rng.random((height, width)) < ignore_frac] = IGNORE
    return labels


def all_mixed_targets(batch: int, height: int, width: int, num_levels: int = 6, num_classes: int = 4,
                      seed: int = 0) -> list[LevelTarget]:
    """Targets where every node of every level is active (all mixed above Q0)."""
    g = torch.Generator().manual_seed(seed)
    out = []
    for level in range(num_levels - 1, -1, -1):
        h, w = height >> level, width >> level
        b, r, c = torch.meshgrid(torch.arange(batch), torch.arange(h), torch.arange(w), indexing="ij")
        coords = torch.stack([b.reshape(-1), r.reshape(-1), c.reshape(-1)], 1)
        value = (torch.full((coords.shape[0],), MIXED, dtype=torch.long) if level else
                 torch.randint(0, num_classes, (coords.shape[0],), generator=g))
        out.append(LevelTarget(level, coords, value))
    return out
