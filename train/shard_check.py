"""Shards must be the files their index describes before `fit` or `eval` trusts them.

A shard replaced by another run's file, truncated, or edited would otherwise be trained on or
scored without a word.  `check_levels` refuses shards of another quadtree depth than the model's.
`check_shards_against_index(dirs)` compares every shard listed in each
DIR/index.json with the file on disk, cheapest check first: the size (`bytes`, in indexes written
since it exists), then the full sha256.  The first mismatch raises ShardDataError naming the file.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from pipeline.base.io_utils import sha256_file
from pipeline.shards.store import INDEX_NAME, ShardError, read_index
from train.data import ShardDataError, ShardDataset

__all__ = ["check_shards_against_index", "check_levels"]


def check_shards_against_index(dirs: Iterable[str | Path]) -> int:
    """Check each listed shard's size and sha256 against its index; returns the number checked."""
    checked = 0
    for d in map(Path, dirs):
        try:
            index = read_index(d)
        except ShardError as exc:
            raise ShardDataError(str(exc)) from None
        for entry in index.get("shards", []):
            _check_entry(d, entry)
            checked += 1
    return checked


def check_levels(dataset: ShardDataset, dirs: Iterable[str | Path], levels: int, setting: str) -> None:
    """The shards must have the model's quadtree levels (level k of the shards trains head k);
    the error names the shard directories and the model setting (`setting`=levels)."""
    if dataset.num_levels != levels:
        raise ShardDataError(f"{', '.join(map(str, dirs))}: shards have {dataset.num_levels} quadtree levels, "
                             f"{setting}={levels} (label them with --num-levels {levels})")


def _check_entry(d: Path, entry: dict) -> None:
    path = d / str(entry.get("file"))
    where = f"{path} (listed in {d / INDEX_NAME})"
    if not path.is_file():
        raise ShardDataError(f"{where}: missing")
    size = path.stat().st_size
    if "bytes" in entry and int(entry["bytes"]) != size:
        raise ShardDataError(f"{where}: {size} bytes, the index says {entry['bytes']}: not the file that "
                             "was indexed (replaced, truncated or still being written)")
    digest = sha256_file(path)
    if entry.get("sha256") != digest:
        raise ShardDataError(f"{where}: sha256 {digest[:12]}... differs from the index's "
                             f"{str(entry.get('sha256'))[:12]}...: the file changed after labelling "
                             "(rerun `qseg-pipeline labels` on it, or `qseg-pipeline verify`)")
