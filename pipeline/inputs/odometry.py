"""The KITTI odometry layout: finding its sequences and listing their frames (used by pipeline.inputs.kitti).

Layout (the official `data_odometry_color` download; paths relative to the sequences folder):

    NN/image_2/<6 digits>.png   left colour camera (or .jpg: pipeline.inputs.frame_files)
    NN/image_3/<6 digits>.png   right colour camera
    NN/calib.txt                P0..P3 (3x4 each); P2/P3 are the colour cameras, no GT disparity

The root handed to qseg may be the folder that holds `dataset/`, the `dataset/` folder itself, or the
`sequences/` folder: every path stored in a record stays relative to that root.  Each sequence is one
"drive" for split purposes (its frames are consecutive, 10 Hz, so frames of one sequence in two splits
would leak near-duplicates).  Calibration is checked once per sequence: a calib.txt that is missing,
malformed or lacks P2/P3 skips that sequence with one entry naming the file and the cause.
"""

from __future__ import annotations

import re
from pathlib import Path

from labels.errors import FrameError
from pipeline.inputs.calib import read_calib_file, stereo_calibration
from pipeline.inputs.frame_files import IgnoredFiles, stereo_pairs
from pipeline.base.pngio import image_size

__all__ = ["ODOMETRY_KEYS", "SEQUENCE", "sequences_prefix", "is_sequence_folder", "odometry_candidates"]

ODOMETRY_KEYS = ("P2", "P3")
SEQUENCE = re.compile(r"^\d{2}$")
_FRAME = re.compile(r"^\d{6}$")  # a frame's file name without its suffix
# Where the sequence folders may sit below the root, most specific first ('' = the root itself).
_PREFIXES = ("dataset/sequences", "sequences", "")


def _is_sequence(path: Path) -> bool:
    return bool(SEQUENCE.match(path.name)) and (path / "image_2").is_dir()


def _sequence_dirs(base: Path) -> list[Path]:
    try:
        return sorted(p for p in base.iterdir() if p.is_dir() and _is_sequence(p))
    except OSError:
        return []


def sequences_prefix(root: Path) -> str | None:
    """The path from `root` to the folder holding the NN/ sequences ('' = root itself), or None."""
    for prefix in _PREFIXES:
        if _sequence_dirs(root / prefix if prefix else root):
            return prefix
    return None


def is_sequence_folder(path: Path) -> bool:
    """True for one odometry sequence folder (`.../sequences/00`), a common wrong root."""
    return _is_sequence(path) and (path / "calib.txt").is_file()


def _first_size(root: Path, lefts: list[str]) -> tuple[int, int]:
    """(width, height) of the first of the left images `lefts` (relative to `root`) whose header reads;
    FrameError when none does."""
    for rel in lefts:
        try:
            return image_size(root / rel)
        except FrameError:
            continue  # this frame is reported on its own when it is scanned
    raise FrameError(f"{(root / lefts[0]).parent}: no readable frame to check the calibration against")


def odometry_candidates(root: Path, ignored: IgnoredFiles | None = None
                        ) -> tuple[list[dict[str, str]], list[tuple[str, str]]]:
    """Candidate frames of every sequence under `root`, and (path, reason) for each sequence skipped.

    A candidate is the dict of FrameRecord fields except size and intrinsics: frame_id
    `odometry_<NN>_<6 digits>`, drive = the sequence folder name `NN`, no date, subset or GT.
    Image files not taken are counted in `ignored`.
    """
    ignored = IgnoredFiles() if ignored is None else ignored
    prefix = sequences_prefix(root)
    if prefix is None:
        return [], []
    out, skipped = [], []
    for seq_dir in _sequence_dirs(root / prefix if prefix else root):
        seq = seq_dir.name
        rel = f"{prefix}/{seq}" if prefix else seq
        pairs = stereo_pairs(root, f"{rel}/image_2", f"{rel}/image_3", _FRAME, "<6 digits>", ignored)
        if not pairs:
            skipped.append((f"{rel}/image_2", f"sequence {seq}: no <6 digits>.png|.jpg frames in image_2"))
            continue
        calib_rel = f"{rel}/calib.txt"
        try:
            # the whole sequence's calibration, checked with its first frame's size (each frame's own
            # size is checked again when it is scanned)
            width, height = _first_size(root, [left for _, left, _ in pairs])
            stereo_calibration(root / calib_rel, *ODOMETRY_KEYS, width, height, entries=read_calib_file(root / calib_rel))
        except FrameError as exc:
            skipped.append((calib_rel, f"sequence {seq} ({len(pairs)} frames) skipped: {exc}"))
            continue
        for idx, left, right in pairs:
            out.append(dict(
                layout="odometry", date="", drive=seq, frame=idx, subset="", frame_id=f"odometry_{seq}_{idx}",
                left=left, right=right, calib=calib_rel, gt="",
            ))
    return out, skipped
