"""Test helpers of the shard tools (stats, inspect, verify): small label maps, shards, brute force."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from labels.quadtree import IGNORE, compile_quadtree
from pipeline.base.io_utils import config_hash
from pipeline.shards.store import LabelledFrame, ShardWriter, index_entry, shard_name, write_index

HEIGHT, WIDTH, LEVELS = 64, 128, 6
CONFIG = {"labels": {"close_m": 10.0, "middle_m": 20.0}}
ATTRS = {"config": CONFIG, "config_hash": config_hash(CONFIG), "manifest_hash": "m" * 64, "depth_backend": "gt"}


def random_label(seed: int, height: int = HEIGHT, width: int = WIDTH) -> np.ndarray:
    """(H, W) uint8 label map with structure at every scale: a road band, big and small boxes of
    the obstacle classes, single-pixel islands, scattered ignore pixels and an ignore corner (so
    some cells are all-ignore)."""
    rng = np.random.default_rng(seed)
    label = np.full((height, width), 3, np.uint8)
    label[height // 2:] = 0
    for size in (32, 16, 8, 4, 2, 1):
        for _ in range(3):  # boxes in the left half only, so the right half has pure Q5 cells
            y, x = rng.integers(0, height - size + 1), rng.integers(0, width // 2 - size + 1)
            label[y:y + size, x:x + size] = rng.integers(0, 4)
    label[: height // 4, : width // 4] = IGNORE  # a 16x32 hole: whole ignore cells at Q4 and finer
    label[rng.random((height, width)) < 0.03] = IGNORE
    return label


def labelled_frame(seed: int, label: np.ndarray, split: str, drive: str) -> LabelledFrame:
    """A LabelledFrame around `label` with a noise image and plausible metadata."""
    h, w = label.shape
    rng = np.random.default_rng(seed + 1000)
    return LabelledFrame(
        frame_id=f"frame_{seed:04d}", drive=drive, split=split,
        image=rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8), label=label,
        levels=compile_quadtree(label, LEVELS), calib=np.array([700.0, 700.0, w / 2, h / 2, 0.54]),
        crop=np.array([0, 0, w, h], np.int32), orig_size=np.array([w, h], np.int32),
        ground_plane=np.array([0.0, -1.0, 0.0, 1.65]), ground_surface=np.array([1.65] * 6 + [0.0, 0.0]), ground_source=0,
    )


def write_shards(out: Path, frames_per_shard: tuple[int, ...] = (3, 2), seed: int = 0) -> list[np.ndarray]:
    """Write shards of random label maps into `out` plus index.json; return the label maps in order.

    Frames alternate between splits train/val and drives d0/d1/d2."""
    labels, k = [], 0
    entries = []
    for g, n in enumerate(frames_per_shard):
        path = out / shard_name(g)
        with ShardWriter(path, height=HEIGHT, width=WIDTH, num_levels=LEVELS, attrs=ATTRS) as writer:
            for _ in range(n):
                label = random_label(seed + k)
                writer.add(labelled_frame(seed + k, label, ("train", "val")[k % 2], f"d{k % 3}"))
                labels.append(label)
                k += 1
        entries.append(index_entry(path))
    write_index(out, {"schema_version": 1, "config_hash": ATTRS["config_hash"],
                      "manifest_hash": ATTRS["manifest_hash"], "num_frames": k, "image_height": HEIGHT,
                      "image_width": WIDTH, "num_levels": LEVELS, "shards": entries})
    return labels


def frame_table(class_count, nodes, leaves, area, **keys) -> pd.DataFrame:
    """A frame table shaped like ShardReader.frame_table() from (N, 5) and (N, L) arrays."""
    cols = dict(keys)
    for j, name in enumerate(["ground", "close", "middle", "far", "ignore"]):
        cols[f"count_{name}"] = np.asarray(class_count)[:, j]
    L = np.asarray(nodes).shape[1]
    for prefix, a in (("nodes", nodes), ("leaves", leaves), ("leaf_area", area)):
        for j in range(L):
            cols[f"{prefix}_q{L - 1 - j}"] = np.asarray(a)[:, j]
    return pd.DataFrame(cols)


def _pure(block: np.ndarray) -> bool:
    """A cell is a leaf when its valid pixels agree (or it has none)."""
    valid = block[block != IGNORE]
    return valid.size == 0 or (valid == valid[0]).all()


def brute_force_counts(label: np.ndarray, num_levels: int = LEVELS):
    """Class counts (5,) and per level coarse to fine nodes, leaves, leaf area, by looping over
    cells: a cell of level l is a node when its parent is a mixed node (or l is the coarsest)."""
    h, w = label.shape
    classes = np.array([(label == c).sum() for c in range(4)] + [(label == IGNORE).sum()])
    nodes, leaves, area = [], [], []
    is_node_parent = None  # set of (row, col) of mixed nodes one level coarser
    for level in range(num_levels - 1, -1, -1):
        s = 1 << level
        n = lv = 0
        mixed = set()
        for r in range(h // s):
            for c in range(w // s):
                if is_node_parent is not None and (r // 2, c // 2) not in is_node_parent:
                    continue
                n += 1
                if _pure(label[r * s:(r + 1) * s, c * s:(c + 1) * s]):
                    lv += 1
                else:
                    mixed.add((r, c))
        nodes.append(n), leaves.append(lv), area.append(lv * s * s)
        is_node_parent = mixed
    return classes, np.array(nodes), np.array(leaves), np.array(area)


__all__ = ["HEIGHT", "WIDTH", "LEVELS", "ATTRS", "random_label", "labelled_frame", "write_shards",
           "frame_table", "brute_force_counts"]
