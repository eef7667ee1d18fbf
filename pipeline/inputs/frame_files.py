"""Which files of a KITTI image folder are frames: PNG or JPEG (PNG first), the others counted with why.

KITTI ships PNG; many copies on disk are JPEG (monodepth2's instructions convert the raw release to
`.jpg`, quality 92, same names).  A folder may hold both for one frame (a half-finished conversion):
the PNG is read.  Every image file not taken is counted under one reason (another image format, a
name outside the layout's pattern, a JPEG beside its PNG), so a root of unreadable files says so
instead of "no usable stereo frames".  Only pipeline.inputs.kitti and pipeline.inputs.odometry use this.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["READ_SUFFIXES", "IgnoredFiles", "ignored_lines", "frame_names", "list_names", "stereo_pairs"]

# suffixes read as frames, in order of preference when one frame has several
READ_SUFFIXES = (".png", ".jpg", ".jpeg")
# image files that are counted as not read (anything else, e.g. timestamps.txt, is not an image)
_OTHER_IMAGES = frozenset({".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".pnm", ".webp", ".gif", ".exr",
                           ".jp2", ".heic", ".jxl", ".npy"})
_PATTERN_TEXT = "|".join(READ_SUFFIXES)


@dataclass
class IgnoredFiles:
    """Image files a scan did not take: reason -> [count, first path] (paths relative to the root)."""

    by_reason: dict[str, list] = field(default_factory=dict)

    def add(self, reason: str, path: str) -> None:
        entry = self.by_reason.setdefault(reason, [0, path])
        entry[0] += 1

    def rows(self) -> list[dict]:
        """[{"reason", "count", "example"}], most frequent first (JSON-ready)."""
        items = sorted(self.by_reason.items(), key=lambda kv: (-kv[1][0], kv[0]))
        return [dict(reason=r, count=c, example=e) for r, (c, e) in items]


def ignored_lines(rows: Iterable[dict]) -> list[str]:
    """One line per reason: 'skipped 12 files: .bmp is not read (frames are .png|.jpg|.jpeg); e.g. PATH'."""
    return [f"skipped {r['count']} file{'s' if r['count'] != 1 else ''}: {r['reason']}; e.g. {r['example']}"
            for r in rows]



def list_names(folder: Path) -> list[str]:
    """File names in `folder`, sorted ([] when it is missing or unreadable)."""
    try:
        return sorted(e.name for e in os.scandir(folder) if not e.is_dir())
    except OSError:
        return []


def frame_names(names: Iterable[str], stem: re.Pattern, what: str, folder_rel: str,
                ignored: IgnoredFiles, other_stem: re.Pattern | None = None,
                other_reason: str = "") -> dict[str, str]:
    """{frame stem: file name} of the frames among `names`, the PNG where a stem has several files.

    `stem` matches a frame's name without its suffix (e.g. `^\\d{10}$`), `what` describes it for the
    reason ('<10 digits>'); files matching `other_stem` are counted under `other_reason` (image
    files of the layout that are not frames of it, e.g. stereo 2015's `_11` frames).  Every image
    file not taken is added to `ignored` with its path `folder_rel/name`.
    """
    found: dict[str, list[str]] = {}
    for name in names:
        base, suffix = os.path.splitext(name)
        low = suffix.lower()
        rel = f"{folder_rel}/{name}"
        if low in READ_SUFFIXES:
            if stem.match(base):
                found.setdefault(base, []).append(name)
            elif other_stem is not None and other_stem.match(base):
                ignored.add(other_reason, rel)
            else:
                ignored.add(f"name is not {what}{_PATTERN_TEXT}", rel)
        elif low in _OTHER_IMAGES:
            ignored.add(f"{low} is not read (frames are {_PATTERN_TEXT})", rel)
    out = {}
    for base, files in found.items():
        files.sort(key=lambda n: (READ_SUFFIXES.index(os.path.splitext(n)[1].lower()), n))
        out[base] = files[0]
        kept = os.path.splitext(files[0])[1]
        for extra in files[1:]:
            ignored.add(f"{os.path.splitext(extra)[1]} beside a {kept} of the same frame ({kept} is read)",
                        f"{folder_rel}/{extra}")
    return dict(sorted(out.items()))


def stereo_pairs(root: Path, left_rel: str, right_rel: str, stem: re.Pattern, what: str, ignored: IgnoredFiles,
                 other: re.Pattern | None = None, other_why: str = "") -> list[tuple[str, str, str]]:
    """(stem, left path, right path) of each frame in the left folder, paths relative to `root`.

    Each side takes its own file (PNG first, pipeline.inputs.frame_files); a frame missing on the right
    gets the left's name there, so the scan reports that right image as missing."""
    lefts = frame_names(list_names(root / left_rel), stem, what, left_rel, ignored, other, other_why)
    rights = frame_names(list_names(root / right_rel), stem, what, right_rel, ignored, other, other_why)
    return [(base, f"{left_rel}/{name}", f"{right_rel}/{rights.get(base, name)}") for base, name in lefts.items()]
