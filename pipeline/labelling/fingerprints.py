"""What a shard records about its frames' inputs, so that a resume notices frames that changed.

The manifest hash covers paths, image sizes and calibration, not pixels: a frame whose PNGs were
replaced by others of the same size keeps its manifest row.  So every shard records, for each frame
of its group (labelled or failed), `frame_fingerprint`: sha256 over the frame's manifest row and the
bytes of its input files (left, right, GT, calibration; a missing or unreadable file hashes as
such).  Content, not modification times: a copy of the root (new mtimes) resumes and gives
byte-identical shards.  A resume recomputes the fingerprints of the groups it would keep (reading
each input file once, as it already reads each kept shard for its sha256) and relabels the groups
whose fingerprints differ (`changed_frames`).

`frames_hash` identifies the frames a scan considered (listed or skipped), so that a manifest that
differs from the run's only in which frames failed the scan (a missing image put back) is known as
the same run (`pipeline.labelling.output.prepare_output`).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from pipeline.base.io_utils import canonical_json

__all__ = ["INPUT_COLUMNS", "FingerprintInputs", "GroupInputs", "frame_fingerprint", "frames_hash",
           "changed_frames", "changed_note", "FINGERPRINT_CHARS"]

INPUT_COLUMNS = ("left", "right", "gt", "calib")  # the manifest columns naming a frame's input files
FINGERPRINT_CHARS = 32  # hex characters kept of each frame's sha256 (128 bits)
_BLOCK = 1 << 20


def _cell(value: Any) -> str:
    """A manifest cell as text; pandas reads an empty cell as NaN."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return str(value)


def _file_digest(path: Path) -> str:
    """sha256 of the file's bytes, or 'missing' / 'unreadable (cause)'."""
    digest = hashlib.sha256()
    try:
        with open(path, "rb") as f:
            while block := f.read(_BLOCK):
                digest.update(block)
    except FileNotFoundError:
        return "missing"
    except OSError as exc:
        return f"unreadable ({exc.strerror or type(exc).__name__})"
    return digest.hexdigest()


def frame_fingerprint(root: Path, row: dict[str, Any]) -> str:
    """The first FINGERPRINT_CHARS hex characters of sha256 over manifest `row` (every column, as
    text) and the content of each input file it names (INPUT_COLUMNS, relative to `root`)."""
    cells = {k: _cell(v) for k, v in sorted(row.items())}
    files = {c: _file_digest(root / cells[c]) for c in INPUT_COLUMNS if cells.get(c)}
    return hashlib.sha256(canonical_json({"row": cells, "files": files}).encode()).hexdigest()[:FINGERPRINT_CHARS]


class FingerprintInputs:
    """Manifest position -> frame_fingerprint, for a manifest with a root and file columns.

    `of(manifest)` gives None for a manifest without them (an in-memory test manifest): its shards
    record no fingerprints and resumes compare none."""

    def __init__(self, root: Path, rows: list[dict[str, Any]]) -> None:
        self.root, self.rows = Path(root), rows

    @classmethod
    def of(cls, manifest: Any) -> "FingerprintInputs | None":
        root, rows = getattr(manifest, "root", None), manifest.rows
        if root is None or not {"left", "right"} <= set(rows.columns):
            return None
        return cls(root, rows.to_dict("records"))

    def __call__(self, i: int) -> str:
        return frame_fingerprint(self.root, self.rows[i])


def frames_hash(manifest: Any) -> str | None:
    """sha256 over the sorted left-image paths of the manifest's frames and of the frames its scan
    skipped: equal for two scans of one root that differ only in which frames failed.  None for a
    manifest without a `left` column."""
    rows = manifest.rows
    if "left" not in rows.columns:
        return None
    paths = sorted({*map(_cell, rows["left"]), *(str(path) for path, _reason in getattr(manifest, "skipped", []))})
    return hashlib.sha256(canonical_json(paths).encode()).hexdigest()


def changed_frames(recorded: list[list[str]], current: list[tuple[str, str]]) -> list[str]:
    """Frame ids of the group whose fingerprint differs between the shard's `input_files`
    attribute `recorded` ([[frame_id, fingerprint], ...]) and `current` ((frame_id, fingerprint) of
    the group's frames now); every frame of `current` when the two list other frames."""
    if [fid for fid, _ in recorded] != [fid for fid, _ in current]:
        return [fid for fid, _ in current]
    return [fid for (fid, now), (_, then) in zip(current, recorded) if now != then]


def changed_note(name: str, changed: list[str], frames: int) -> str:
    """'relabelling shard-00003.h5: 2 frames' files changed (a, b)' (the first 5 ids named)."""
    shown = ", ".join(changed[:5]) + (f" and {len(changed) - 5} more" if len(changed) > 5 else "")
    what = "1 frame's files" if len(changed) == 1 else f"{len(changed)} of its {frames} frames' files"
    return f"relabelling {name}: {what} changed ({shown})"


@dataclass(frozen=True)
class GroupInputs:
    """What a resume checks a shard of group g against (`pipeline.labelling.output.verified_kept`):
    the manifest's frame ids, K frames per group, the fingerprint of manifest position i (None: none
    recorded), the manifest's frames_hash, and whether shards holding failed frames are relabelled."""

    frame_ids: list[str]
    frames_per_shard: int
    fingerprint: Callable[[int], str] | None = None
    frames_hash: str | None = None
    retry_failed: bool = False

    def current(self, g: int) -> list[tuple[str, str]]:
        """(frame_id, fingerprint now) of group g's frames, in manifest order."""
        k = self.frames_per_shard
        positions = range(g * k, min((g + 1) * k, len(self.frame_ids)))
        return [(self.frame_ids[i], self.fingerprint(i) if self.fingerprint else "") for i in positions]
