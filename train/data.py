"""Training samples from HDF5 shards: a Dataset over shard directories, augmentation and collate.

A sample (`ShardDataset[i]`) is a dict:
    "image":    (3, H, W) float32 RGB in [0, 1] (the model normalises inside)
    "label":    (H, W) uint8 reference map (0..3 classes, 255 ignore), flipped with the image
    "levels":   list of (level, yx (N, 2) int64 [row, col] in the (H >> level, W >> level) grid,
                value (N,) int64 in {0..3, 4 mixed, 255 ignore}), coarse to fine, row-major
    "frame_id": str
`collate` batches samples into a `Batch` whose `targets` are the contract's `LevelTarget`s
(coords (N, 3) int64 [b, row, col]).

Files are opened lazily, once per process: a DataLoader worker forked from the parent opens its
own HDF5 handles on first use (HDF5 handles do not survive a fork).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch.utils.data import Dataset

from pipeline.base.io_utils import first_sentence
from pipeline.shards.store import ShardError, ShardReader, read_index
from train.augment_geometry import apply_scale_crop, draw_scale_crop, levels_from_label
from train.errors import TrainError

__all__ = ["ShardDataError", "Augment", "LevelTarget", "Batch", "ShardDataset", "collate",
           "image_to_tensor", "flip_levels"]


class ShardDataError(TrainError, ValueError):
    """Shard directories that cannot be used (missing index, wrong schema, no frames of a split)."""


class LevelTarget(NamedTuple):
    """One quadtree level of a batch: nodes of every image, each row-major within its image."""

    level: int
    coords: torch.Tensor  # (N, 3) int64 [b, row, col]
    value: torch.Tensor  # (N,) int64: 0..3 class, 4 mixed, 255 ignore leaf


class Batch(NamedTuple):
    images: torch.Tensor  # (B, 3, H, W) float32 RGB in [0, 1]
    targets: list[LevelTarget]  # coarse to fine
    labels: torch.Tensor  # (B, H, W) uint8 reference maps
    frame_ids: list[str]


@dataclass(frozen=True)
class Augment:
    """Training augmentation; the draws come from the per-sample seed, so runs are reproducible.

    hflip: flip probability; jitter: brightness/contrast/saturation factors in [1-j, 1+j];
    scale: zoom by a factor in [1, 1 + scale] and crop the original size back out at a random offset
    (train.augment_geometry; the quadtree is compiled again from the zoomed label; 0 disables it, and
    then no draw is made, so runs without it repeat exactly as before it existed).
    """

    hflip: float = 0.5
    jitter: float = 0.2
    scale: float = 0.0

    def __post_init__(self) -> None:
        if not (0.0 <= self.hflip <= 1.0 and 0.0 <= self.jitter < 1.0 and 0.0 <= self.scale <= 1.0):
            raise ValueError(f"Augment(hflip={self.hflip}, jitter={self.jitter}, scale={self.scale}): need "
                             "hflip in [0, 1], jitter in [0, 1), scale in [0, 1]")


def image_to_tensor(image: np.ndarray) -> torch.Tensor:
    """(H, W, 3) uint8 RGB -> (3, H, W) float32 in [0, 1]."""
    return torch.from_numpy(np.ascontiguousarray(image.transpose(2, 0, 1))).float().div_(255.0)


def _jitter(image: np.ndarray, rng: np.random.Generator, strength: float) -> np.ndarray:
    """Photometric jitter of (H, W, 3) uint8 RGB: brightness, contrast, saturation; returns uint8."""
    b, c, s = rng.uniform(1.0 - strength, 1.0 + strength, size=3)
    x = image.astype(np.float32) * b
    x = (x - x.mean()) * c + x.mean()
    gray = x @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    x = gray[..., None] + (x - gray[..., None]) * s
    return np.clip(x + 0.5, 0, 255).astype(np.uint8)


def flip_levels(levels: list[tuple[int, np.ndarray, np.ndarray]], width: int):
    """Mirror node coordinates left-right: col -> (width >> level) - 1 - col, then re-sort row-major."""
    out = []
    for level, yx, value in levels:
        yx = yx.copy()
        yx[:, 1] = (width >> level) - 1 - yx[:, 1]
        order = np.lexsort((yx[:, 1], yx[:, 0]))
        out.append((level, yx[order], value[order]))
    return out


class ShardDataset(Dataset):
    """Frames of one split from one or more shard directories (each with `index.json`).

    dirs: shard directories; split: "train", "val" or "test"; augment: None for evaluation;
    seed: base of the per-sample augmentation seed; max_frames: keep the first n frames (0 = all).
    Index with an int, or with (int, epoch) so that augmentation differs per epoch yet repeats
    exactly when a run is resumed.
    """

    def __init__(self, dirs: Sequence[str | Path], split: str, augment: Augment | None = None,
                 seed: int = 0, max_frames: int = 0) -> None:
        if not dirs:
            raise ShardDataError("no shard directory given (set data.shards)")
        self.split, self.augment, self.seed = split, augment, seed
        self._entries: list[tuple[Path, int]] = []
        self.frame_ids: list[str] = []
        shape = None
        for d in map(Path, dirs):
            index = _read_index(d)
            this = (int(index["image_height"]), int(index["image_width"]), int(index["num_levels"]))
            if shape is not None and this != shape:
                raise ShardDataError(f"{d}: frames are HxWxL={this}, other shard dirs {shape}")
            shape = this
            self._add_dir(d, index)
        self.height, self.width, self.num_levels = shape
        if max_frames:
            self._entries, self.frame_ids = self._entries[:max_frames], self.frame_ids[:max_frames]
        if not self._entries:
            raise ShardDataError(f"no frame of split {split!r} in {', '.join(map(str, dirs))}")
        self._readers: dict[Path, ShardReader] = {}
        self._pid = os.getpid()

    def _add_dir(self, d: Path, index: dict) -> None:
        for shard in index["shards"]:
            if shard.get("splits", {}).get(self.split, 0) == 0:
                continue
            path = d / shard["file"]
            if not path.is_file():
                raise ShardDataError(f"{path}: listed in {d / 'index.json'} but missing")
            reader = ShardReader(path)
            table = reader.frame_table()
            _close(reader)
            splits = table["split"].astype(str).to_numpy()
            for i in np.flatnonzero(splits == self.split):
                self._entries.append((path, int(i)))
                self.frame_ids.append(str(table["frame_id"].iloc[i]))

    def __len__(self) -> int:
        return len(self._entries)

    def _reader(self, path: Path) -> ShardReader:
        if os.getpid() != self._pid:  # forked into a worker: never reuse the parent's handles
            self._readers, self._pid = {}, os.getpid()
        if path not in self._readers:
            self._readers[path] = ShardReader(path)
        return self._readers[path]

    def read_raw(self, i: int) -> tuple[np.ndarray, np.ndarray, list[tuple[int, np.ndarray, np.ndarray]]]:
        """Frame i un-augmented: image (H, W, 3) uint8, label (H, W) uint8, levels (level, yx, value).

        A read that fails (a flipped byte fails the fletcher32 check) raises ShardDataError naming
        the shard, the frame and the dataset; h5py's own message names none of them.
        """
        path, j = self._entries[i]
        reader = self._reader(path)

        def read(dataset: str, fn):
            try:
                return fn(j)
            except (OSError, KeyError) as exc:
                raise ShardDataError(f"{path}: frame {j} ({self.frame_ids[i]}), dataset {dataset}: cannot read "
                                     f"({first_sentence(exc)}); `qseg-pipeline verify {path.parent}` "
                                     "lists every damaged frame") from None

        levels = [(int(q.level), np.asarray(q.yx, dtype=np.int64), np.asarray(q.value, dtype=np.int64))
                  for q in read("quadtree/q*", reader.read_levels)]
        return read("image", reader.read_image), read("label", reader.read_label), levels

    def __getitem__(self, key: int | tuple[int, int]) -> dict:
        i, epoch = (key, 0) if isinstance(key, (int, np.integer)) else key
        image, label, levels = self.read_raw(int(i))
        if self.augment is not None:
            rng = np.random.default_rng([self.seed, int(epoch), int(i)])
            if rng.random() < self.augment.hflip:
                image, label = image[:, ::-1], label[:, ::-1]
                levels = flip_levels(levels, self.width)
            if self.augment.jitter > 0:
                image = _jitter(image, rng, self.augment.jitter)
            if self.augment.scale > 0:
                plan = draw_scale_crop(rng, self.height, self.width, self.augment.scale)
                image, label = apply_scale_crop(image, label, plan)
                levels = levels_from_label(label, len(levels))
        return {
            "image": image_to_tensor(image),
            "label": torch.from_numpy(np.ascontiguousarray(label)),
            "levels": [(lv, torch.from_numpy(yx), torch.from_numpy(v)) for lv, yx, v in levels],
            "frame_id": self.frame_ids[int(i)],
        }


def collate(samples: list[dict]) -> Batch:
    """Stack images and labels; concatenate each level's nodes with the batch index prepended."""
    targets = []
    for k, (level, _, _) in enumerate(samples[0]["levels"]):
        coords, values = [], []
        for b, s in enumerate(samples):
            lv, yx, v = s["levels"][k]
            assert lv == level, f"sample {b} level {lv} != {level}: shards with different level counts"
            coords.append(torch.cat([torch.full((len(yx), 1), b, dtype=torch.int64), yx], dim=1))
            values.append(v)
        targets.append(LevelTarget(level, torch.cat(coords), torch.cat(values)))
    return Batch(
        images=torch.stack([s["image"] for s in samples]),
        targets=targets,
        labels=torch.stack([s["label"] for s in samples]),
        frame_ids=[s["frame_id"] for s in samples],
    )


def _read_index(d: Path) -> dict:
    if not d.is_dir():
        raise ShardDataError(f"{d}: no such shard directory")
    try:
        index = read_index(d)
    except ShardError as exc:
        raise ShardDataError(str(exc)) from None
    missing = [k for k in ("image_height", "image_width", "num_levels", "shards") if k not in index]
    if missing:
        raise ShardDataError(f"{d / 'index.json'}: lacks {missing}")
    return index


def _close(reader: ShardReader) -> None:
    close = getattr(reader, "close", None)
    if callable(close):
        close()
