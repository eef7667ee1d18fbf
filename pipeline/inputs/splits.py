"""Train / val / test splits: deterministic drive-disjoint assignment, and monodepth2 split files."""

from __future__ import annotations

import hashlib
import os
import re
from pathlib import Path

from pipeline.base.errors import PipelineError

__all__ = ["SPLITS", "assign_splits", "parse_split_file", "split_name_for", "SplitFileError"]

SPLITS = ("train", "val", "test")


class SplitFileError(PipelineError, ValueError):
    """A malformed split file or --split-file argument (message names the file and line)."""


def assign_splits(drive_frames: dict[str, int], val_ratio: float, test_ratio: float, seed: int) -> dict[str, str]:
    """Drive -> split, every drive whole (no drive in two splits).

    Drives are ordered by sha256(seed, drive), so the result depends only on the drive names, the
    seed and the ratios (not on scan order).  When there are at least as many drives as non-empty
    splits, each such split gets one drive first; then each drive goes to the split furthest below
    its frame target (ratio * total frames).
    """
    order = sorted(drive_frames, key=lambda d: hashlib.sha256(f"{seed}:{d}".encode()).hexdigest())
    ratios = {"train": 1.0 - val_ratio - test_ratio, "val": val_ratio, "test": test_ratio}
    wanted = [s for s in ("test", "val", "train") if ratios[s] > 0]
    total = sum(drive_frames.values())
    counts = {s: 0 for s in SPLITS}
    out: dict[str, str] = {}
    rest = order
    if len(order) >= len(wanted):
        for split, drive in zip(wanted, order):
            out[drive] = split
            counts[split] += drive_frames[drive]
        rest = order[len(wanted):]
    for drive in rest:
        # largest deficit in frames; ties go to train, then val, then test
        split = max(SPLITS, key=lambda s: (ratios[s] * total - counts[s] if ratios[s] > 0 else float("-inf"),
                                           -SPLITS.index(s)))
        out[drive] = split
        counts[split] += drive_frames[drive]
    return out


def parse_split_file(path: str | os.PathLike) -> list[tuple[str, int, str, int]]:
    """monodepth2 split file -> [(folder, frame index, side 'l'|'r', line number)].

    Lines look like `2011_09_26/2011_09_26_drive_0022_sync 473 l`; the side is optional ('l').
    Blank lines and lines starting with '#' are ignored.  SplitFileError names the file and line.
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except FileNotFoundError:
        raise SplitFileError(f"{path}: split file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SplitFileError(f"{path}: cannot read split file ({exc})") from None
    out = []
    for lineno, line in enumerate(lines, start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) not in (2, 3) or not fields[1].isdigit():
            raise SplitFileError(f"{path}:{lineno}: expected 'FOLDER INDEX [l|r]', got {line.strip()!r}")
        side = fields[2] if len(fields) == 3 else "l"
        if side not in ("l", "r"):
            raise SplitFileError(f"{path}:{lineno}: side must be l or r, got {side!r}")
        out.append((fields[0].strip("/"), int(fields[1]), side, lineno))
    return out


def split_name_for(arg: str) -> tuple[str, str]:
    """A --split-file argument -> (split, path): `val=PATH`, or a PATH whose file name names exactly
    one split (`train_files.txt`, `eigen_test_files.txt`, `val.txt`)."""
    if "=" in arg and arg.split("=", 1)[0] in SPLITS:
        split, path = arg.split("=", 1)
        return split, path
    stem = Path(arg).stem.lower()
    found = [s for s in SPLITS if re.search(rf"(^|[^a-z]){s}([^a-z]|$)", stem)]
    if len(found) != 1:
        raise SplitFileError(f"{arg}: cannot tell the split from the file name; write train=PATH, val=PATH or test=PATH")
    return found[0], arg
