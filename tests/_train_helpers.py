"""Test helpers of the trainer: a tiny, learnable shard set written through the real shard writer."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from labels.quadtree import IGNORE, compile_quadtree
from pipeline.shards.store import LabelledFrame, ShardWriter, index_entry, write_index

ATTRS = {"config": {"test": True}, "config_hash": "test", "manifest_hash": "test", "depth_backend": "gt"}
# Colour of each class in the images, so that the label is learnable from the pixels.
PALETTE = np.array([[90, 90, 90], [220, 40, 40], [40, 200, 40], [40, 40, 220]], dtype=np.float32)


def scene_label(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """(H, W) uint8: far band on top, ground at the bottom, a few close/middle boxes, some ignore."""
    label = np.full((height, width), 3, np.uint8)
    label[height // 2:] = 0
    for cls in (1, 2, 1):
        h, w = rng.integers(height // 8, height // 3), rng.integers(width // 10, width // 4)
        y, x = rng.integers(height // 4, height - h), rng.integers(0, width - w)
        label[y:y + h, x:x + w] = cls
    label[: height // 16, : width // 8] = IGNORE
    return label


def make_frame(seed: int, split: str, height: int, width: int, num_levels: int = 6) -> LabelledFrame:
    rng = np.random.default_rng(seed)
    label = scene_label(rng, height, width)
    colours = PALETTE[np.minimum(label, 3)] + rng.normal(0, 12, (height, width, 3))
    return LabelledFrame(
        frame_id=f"train_test_{seed:06d}", drive=f"drive_{seed % 4}", split=split,
        image=np.clip(colours, 0, 255).astype(np.uint8), label=label, levels=compile_quadtree(label, num_levels),
        calib=np.array([100.0, 100.0, width / 2, height / 2, 0.54]),
        crop=np.array([0, 0, width, height], np.int32), orig_size=np.array([width, height], np.int32),
        ground_plane=np.array([0.0, 1.0, 0.0, -1.65]), ground_surface=np.array([1.65] * 6 + [0.0, 0.0]), ground_source=0)


def make_train_shards(out: Path, frames: int = 12, height: int = 64, width: int = 128, per_shard: int = 5,
                      val_every: int = 4, seed: int = 0, num_levels: int = 6) -> Path:
    """Write `frames` frames (every `val_every`-th one in val) into shards of `per_shard` + index.json."""
    out.mkdir(parents=True, exist_ok=True)
    entries = []
    for k, start in enumerate(range(0, frames, per_shard)):
        path = out / f"shard-{k:05d}.h5"
        with ShardWriter(path, height=height, width=width, num_levels=num_levels, attrs=ATTRS) as writer:
            for i in range(start, min(frames, start + per_shard)):
                writer.add(make_frame(seed * 1000 + i, "val" if i % val_every == val_every - 1 else "train",
                                      height, width, num_levels))
        entries.append(index_entry(path))
    write_index(out, {"schema_version": 1, "config_hash": "test", "manifest_hash": "test",
                      "num_frames": frames, "image_height": height, "image_width": width, "num_levels": num_levels,
                      "shards": entries})
    return out


def fast_overrides(shards: Path, **extra) -> list[str]:
    """`--set` values for a quick CPU run on the tiny shards: small decoder, one thread, no workers."""
    values = {"data.shards": str(shards), "data.batch_size": 2, "data.num_workers": 0,
              "model.decoder_channels": "[32, 16, 16, 8, 8, 8]", "model.stem_channels": 8,
              "run.threads": 1, "run.log_every": 1, "run.deterministic": "true"}
    values.update({k.replace("__", "."): v for k, v in extra.items()})
    return [f"{k}={v}" for k, v in values.items()]


def set_args(overrides: list[str]) -> list[str]:
    """CLI form of `fast_overrides`: ["--set", "k=v", ...]."""
    return [a for o in overrides for a in ("--set", o)]
