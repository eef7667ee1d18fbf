"""Data manifests: one CSV row per stereo frame of a KITTI root, with a deterministic split by drive.

File format, version 3 (documented for users in data_manifests/README.md): a plain CSV that any
CSV reader takes as it is (`pd.read_csv(path)`), and beside it a JSON sidecar `<name>.qseg.json`
(the whole file name + `.qseg.json`; manifests written by earlier qseg have `<stem>.json`, still read
when the new name is absent):

    raw.csv            frame_id,layout,split,date,drive,frame,left,right,calib,gt,width,height,...
                       2011_09_26_drive_0001_sync_0000000000,raw,train,2011_09_26,...
    raw.csv.qseg.json  {"format": "qseg-manifest", "version": 3, "root": "/abs/kitti", "content_hash": "...", ...}

The content hash covers both files: the sidecar's canonical JSON without the hash (and without the
root, paths under it relative to it), a newline, then the CSV byte for byte, so editing either is
detected and a later stage can record exactly which frames (and which build options) it consumed,
wherever the root lies.  Version 2 sidecars (the absolute root hashed too) are still read, with
their stored hash.  Version 1 files (one `# qseg-manifest 1
{json}` line above the CSV, the hash over the CSV alone) are still read, with their old hash.
Paths are relative to the root; a path that escapes it is refused.
"""

from __future__ import annotations

import hashlib
import io
import json
import logging
import os
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from labels.errors import FrameError
from pipeline import __version__
from pipeline.base.errors import PipelineError
from pipeline.base.frames import StereoFrame
from pipeline.base.io_utils import NAME_MAX, atomic_write_text, canonical_json
from pipeline.inputs.frame_files import ignored_lines
from pipeline.inputs.kitti import LAYOUTS, FrameRecord, LayoutError, load_frame, resolve_inside, scan_root
from pipeline.inputs.rig_checks import BASELINE_M, FOCAL_PX, IMAGE_PX
from pipeline.inputs.splits import SPLITS, SplitFileError, assign_splits, parse_split_file, split_name_for

__all__ = [
    "Manifest", "ManifestConfig", "ManifestError", "COLUMNS", "SPLITS", "build_manifest", "write_manifest",
    "read_manifest", "manifest_or_root", "sidecar_path", "legacy_sidecar_path", "SIDECAR_SUFFIX",
    "split_name_for", "LayoutError",  # re-exported: one import point for the manifest CLI
]

log = logging.getLogger(__name__)
MAGIC = "# qseg-manifest 1 "  # the first line of a version 1 manifest (read, never written)
# The sidecar's "format" and "version".  3: the content hash holds paths relative to the root, so a
# moved or copied root gives the same hash; 2 (still read, its stored hash checked as written): the
# hash covered the absolute root too.
FORMAT, VERSION = "qseg-manifest", 3
READ_VERSIONS = (2, 3)
SIDECAR_SUFFIX = ".qseg.json"  # raw.csv -> raw.csv.qseg.json (sidecar_path)
COLUMNS = ["frame_id", "layout", "split", "date", "drive", "frame", "left", "right", "calib", "gt",
           "width", "height", "fx", "baseline", "has_gt", "subset", "side"]
_STR_COLUMNS = ["frame_id", "layout", "split", "date", "drive", "frame", "left", "right", "calib", "gt",
                "subset", "side"]


class ManifestError(PipelineError, ValueError):
    """A bad manifest, split file or build option (message names the file or value and the cause)."""


@dataclass(frozen=True)
class ManifestConfig:
    """How to build a manifest.

    val_ratio / test_ratio: fractions of frames (by whole drives) for val and test, the rest is train;
    seed: the drive shuffle; strict: any skipped frame is fatal; split_files: (split, path) pairs of
    monodepth2-style split files, which replace the ratio split (only the listed frames are kept);
    decode: fully decode every frame while scanning (slow; catches corrupt data in intact PNGs).
    """

    val_ratio: float = field(default=0.1, metadata={"help": "Fraction of frames (whole drives) for val."})
    test_ratio: float = field(default=0.1, metadata={"help": "Fraction of frames (whole drives) for test."})
    seed: int = field(default=0, metadata={"help": "Seed of the drive shuffle."})
    strict: bool = field(default=False, metadata={"help": "Fail if any frame is skipped."})
    split_files: tuple[tuple[str, str], ...] = ()
    decode: bool = field(default=False, metadata={
        "help": "Decode every image while scanning (slow; catches corrupt PNG data)."})

    def __post_init__(self) -> None:
        for name in ("val_ratio", "test_ratio"):
            if not 0 <= getattr(self, name) < 1:
                raise ManifestError(f"{name} must be within [0, 1), got {getattr(self, name)}")
        if self.val_ratio + self.test_ratio >= 1:
            raise ManifestError(f"val_ratio + test_ratio must be < 1, got {self.val_ratio + self.test_ratio}")
        for split, _path in self.split_files:
            if split not in SPLITS:
                raise ManifestError(f"split file split {split!r}: must be one of {', '.join(SPLITS)}")


class Manifest:
    """A manifest in memory: root (Path), rows (DataFrame, COLUMNS), content_hash, meta, skipped
    (frames, as (path, reason)), ignored_files (image files the scan did not take: one line per reason)."""

    def __init__(self, root: Path, rows: pd.DataFrame, content_hash: str, meta: dict[str, Any],
                 skipped: list[tuple[str, str]] | None = None) -> None:
        self.root = Path(root)
        self.rows = rows
        self.content_hash = content_hash
        self.meta = meta
        self.skipped = list(skipped or [])

    @property
    def ignored_files(self) -> list[str]:
        """'skipped 12 files: .bmp is not read (frames are .png|.jpg|.jpeg); e.g. PATH' per reason."""
        return ignored_lines(self.meta.get("ignored_files", []))

    def __len__(self) -> int:
        return len(self.rows)

    def __repr__(self) -> str:
        return f"Manifest(root={str(self.root)!r}, frames={len(self)}, content_hash={self.content_hash[:12]})"

    @property
    def frame_ids(self) -> list[str]:
        return self.rows["frame_id"].tolist()

    def load_frame(self, i: int) -> StereoFrame:
        """Decode row i (positional) into a StereoFrame; FrameError names the offending file."""
        return load_frame(self.root, self.rows.iloc[i].to_dict())


def build_manifest(root: str | os.PathLike, config: ManifestConfig = ManifestConfig(),
                   progress: bool = False) -> Manifest:
    """Scan `root` (any KITTI layout) into a Manifest; ManifestError with --strict semantics.

    Raises LayoutError for a missing or unknown root, ManifestError for bad split files or (strict)
    any skipped frame.  `progress`: a scan progress line on a terminal (`scan_root`)."""
    root = Path(root)
    found = scan_root(root, decode=config.decode, progress=progress)
    records, skipped = found.records, found.skipped
    layout = records[0].layout if records else None
    if config.split_files:
        try:
            records, split_of, listed_skips = _from_split_files(root, records, config.split_files)
        except SplitFileError as exc:
            raise ManifestError(str(exc)) from None
        skipped = skipped + listed_skips
    else:
        drives: dict[str, int] = {}
        for rec in records:
            drives[rec.drive] = drives.get(rec.drive, 0) + 1
        drive_split = assign_splits(drives, config.val_ratio, config.test_ratio, config.seed)
        split_of = {rec.frame_id: drive_split[rec.drive] for rec in records}
    if config.strict and skipped:
        path, reason = skipped[0]
        raise ManifestError(f"{len(skipped)} frame(s) skipped under --strict; first: {path}: {reason}")
    if not records:
        first = f"; first: {skipped[0][0]}: {skipped[0][1]}" if skipped else ""
        files = "".join(f"; {line}" for line in ignored_lines(found.ignored))
        raise ManifestError(f"{root}: no usable stereo frames ({len(skipped)} skipped{first}{files})")
    _refuse_repeated_ids(root, records)
    rows = pd.DataFrame([{**rec.as_row(), "split": split_of[rec.frame_id]} for rec in records])[COLUMNS]
    body = _csv_body(rows)
    # "ignored_files" only where there are some: a root of frames alone gives the sidecar as before
    ignored = {"ignored_files": found.ignored} if found.ignored else {}
    meta = _seal(dict(
        root=str(root.resolve()), layout=layout or "", num_frames=len(rows),
        split_counts={s: int((rows["split"] == s).sum()) for s in SPLITS},
        config=_config_dict(config), skipped=[list(s) for s in skipped], qseg_version=__version__, **ignored,
    ), body)
    return Manifest(root.resolve(), _parse_body(body, "<memory>"), meta["content_hash"], meta, skipped)


def _refuse_repeated_ids(root: Path, records: list[FrameRecord]) -> None:
    """A manifest never holds one frame id twice (every stage after it refuses such a file)."""
    first: dict[str, FrameRecord] = {}
    for rec in records:
        if rec.frame_id in first:
            raise ManifestError(f"{root}: frame id {rec.frame_id} appears twice ({first[rec.frame_id].left} and "
                                f"{rec.left}); give each frame one place in the root")
        first[rec.frame_id] = rec


def sidecar_path(path: str | os.PathLike) -> Path:
    """The JSON sidecar of manifest CSV `path`: the whole file name + SIDECAR_SUFFIX, `raw.csv` ->
    `raw.csv.qseg.json`.  From the whole name, so that `m.csv` and `m.txt` have two sidecars, and
    a name no one gives an output by accident (`... --json > raw.json` cannot clobber it)."""
    path = Path(path)
    return path.with_name(path.name + SIDECAR_SUFFIX)


def legacy_sidecar_path(path: str | os.PathLike) -> Path:
    """Where earlier qseg wrote the sidecar (`raw.csv` -> `raw.json`); still read when
    `sidecar_path` is absent."""
    return Path(path).with_suffix(".json")


def _found_sidecar(path: Path) -> Path:
    """The sidecar a reader uses: the current name, else the legacy one if it exists, else the current."""
    side, legacy = sidecar_path(path), legacy_sidecar_path(path)
    return legacy if not side.exists() and legacy != path and legacy.exists() else side


def write_manifest(manifest: Manifest, path: str | os.PathLike) -> None:
    """Write the CSV and then its sidecar (the commit), each atomically (temporary name, rename)."""
    path, side = Path(path), sidecar_path(path)
    if path.name.endswith(SIDECAR_SUFFIX):
        raise ManifestError(f"{path}: a manifest CSV must not end in {SIDECAR_SUFFIX} (the name of its sidecar)")
    if len(os.fsencode(side.name)) > NAME_MAX:  # before the CSV: never a CSV without its sidecar
        raise ManifestError(f"{path}: file name too long for its sidecar {side.name[:12]}...{SIDECAR_SUFFIX} "
                            f"({len(os.fsencode(side.name))} bytes, at most {NAME_MAX}); use a name of at most "
                            f"{NAME_MAX - len(SIDECAR_SUFFIX)} bytes")
    body = _csv_body(manifest.rows[COLUMNS])
    meta = _seal(manifest.meta, body)
    atomic_write_text(path, body)
    atomic_write_text(side, json.dumps(meta, indent=1, sort_keys=True) + "\n")


def read_manifest(path: str | os.PathLike, root: str | os.PathLike | None = None) -> Manifest:
    """Read a manifest CSV and its sidecar (or a version 1 file); `root` overrides the recorded root
    (a KITTI copy moved elsewhere).

    Raises ManifestError naming the file: missing CSV or sidecar, content edited after writing
    (hash mismatch), missing columns, bad values, or a path that escapes the root."""
    path = Path(path)
    text = _read_text(path, "manifest")
    meta, body = _split_v1(path, text) if text.startswith(MAGIC) else (_read_sidecar(path, text), text)
    content_hash = meta["content_hash"]
    rows = _parse_body(body, str(path))
    base = Path(root) if root is not None else Path(meta.get("root", ""))
    _validate_rows(rows, base, path)
    return Manifest(base, rows, content_hash, meta, [tuple(s) for s in meta.get("skipped", [])])


def manifest_or_root(path: str | os.PathLike, progress: bool = False) -> Manifest:
    """A manifest file, or a KITTI root scanned on the fly (default splits; skips are logged;
    `progress`: the scan's progress line on a terminal)."""
    path = Path(path)
    if path.is_dir():
        manifest = build_manifest(path, progress=progress)
        for skipped_path, reason in manifest.skipped:
            log.warning("skipped %s: %s", skipped_path, reason)
        for line in manifest.ignored_files:
            log.warning("%s", line)
        return manifest
    if not path.exists():
        raise ManifestError(f"{path}: neither a manifest file nor a KITTI root directory")
    return read_manifest(path)


def _config_dict(config: ManifestConfig) -> dict[str, Any]:
    out = asdict(config)
    out["split_files"] = [[s, str(p)] for s, p in config.split_files]
    return out


def _hash(body: str) -> str:
    return hashlib.sha256(body.encode()).hexdigest()


def _seal(meta: dict[str, Any], body: str) -> dict[str, Any]:
    """The sidecar for CSV text `body`: meta as plain JSON values (so that it hashes the same after
    a round trip through the file), format and version set, and the content hash over both."""
    meta = _plain(meta)
    meta.update(format=FORMAT, version=VERSION)
    return {**meta, "content_hash": _content_hash(meta, body)}


def _plain(meta: dict[str, Any]) -> dict[str, Any]:
    """The sidecar's keys but content_hash, as plain JSON values."""
    return json.loads(canonical_json({k: v for k, v in meta.items() if k != "content_hash"}))


def _content_hash(meta: dict[str, Any], body: str) -> str:
    """sha256 of the sidecar's keys (`_plain`) as canonical JSON, a newline, then the CSV text.

    Version 3 hashes them without `root` and with every path under the root written relative to it
    (a skip reason may name a file by its absolute path), so the hash says which frames, not where
    they lie; version 2 hashed them as they are."""
    if meta.get("version") == 2:
        return _hash(canonical_json(meta) + "\n" + body)
    root = str(meta.get("root", ""))
    where = {k: v for k, v in meta.items() if k != "root"}
    return _hash(canonical_json(_relative_to(root, where) if root.rstrip("/") else where) + "\n" + body)


def _relative_to(root: str, value: Any) -> Any:
    """value (plain JSON) with each `root/` inside its strings removed."""
    prefix = root.rstrip("/") + "/"
    if isinstance(value, str):
        return value.replace(prefix, "")
    if isinstance(value, list):
        return [_relative_to(root, v) for v in value]
    if isinstance(value, dict):
        return {k: _relative_to(root, v) for k, v in value.items()}
    return value


def _read_text(path: Path, what: str) -> str:
    try:
        return path.read_text()
    except FileNotFoundError:
        raise ManifestError(f"{path}: {what} not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ManifestError(f"{path}: cannot read {what} ({exc})") from None


def _read_sidecar(path: Path, body: str) -> dict[str, Any]:
    """The checked sidecar of CSV `path` whose text is `body` (version 2 or 3)."""
    if path.name.endswith(SIDECAR_SUFFIX):
        raise ManifestError(f"{path}: this is a manifest sidecar; give its CSV "
                            f"({path.with_name(path.name.removesuffix(SIDECAR_SUFFIX))})")
    side = _found_sidecar(path)
    if not side.exists() and legacy_sidecar_path(path) == path:
        raise ManifestError(f"{path}: this is a manifest sidecar; give its CSV ({path.with_suffix('.csv')})")
    if not side.exists():
        raise ManifestError(f"{side}: manifest sidecar not found (it holds the root and content hash of "
                            f"{path.name}; write manifests with `qseg-pipeline manifest`)")
    try:
        meta = json.loads(_read_text(side, "manifest sidecar"))
    except json.JSONDecodeError as exc:
        raise ManifestError(f"{side}: manifest sidecar is not valid JSON ({exc.msg})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("version") not in READ_VERSIONS:
        versions = " or ".join(map(str, READ_VERSIONS))
        raise ManifestError(f"{side}: not a qseg manifest sidecar (needs format {FORMAT!r}, version {versions})")
    if meta.get("content_hash") != _content_hash(_plain(meta), body):
        raise ManifestError(f"{path}: content hash mismatch: {path.name} or {side.name} was edited after "
                            "writing (rebuild it with `qseg-pipeline manifest`)")
    return meta


def _split_v1(path: Path, text: str) -> tuple[dict[str, Any], str]:
    """A version 1 file: the metadata line (its hash covers the CSV below alone) and the CSV."""
    first, _, body = text.partition("\n")
    try:
        meta = json.loads(first[len(MAGIC):])
    except json.JSONDecodeError as exc:
        raise ManifestError(f"{path}: malformed metadata line ({exc.msg})") from None
    if meta.get("content_hash") != _hash(body):
        raise ManifestError(f"{path}: content hash mismatch: rows were edited after writing "
                            "(rebuild it with `qseg-pipeline manifest`)")
    return meta, body


def _csv_body(rows: pd.DataFrame) -> str:
    buf = io.StringIO()
    rows.to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def _parse_body(body: str, where: str) -> pd.DataFrame:
    try:
        rows = pd.read_csv(io.StringIO(body), dtype={c: str for c in _STR_COLUMNS}, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise ManifestError(f"{where}: malformed manifest CSV ({exc})") from None
    missing = [c for c in COLUMNS if c not in rows.columns]
    if missing:
        raise ManifestError(f"{where}: manifest lacks column(s) {', '.join(missing)}")
    rows["has_gt"] = rows["has_gt"].astype(str).str.lower().isin(["true", "1"])
    return rows


# Numeric columns: (plausible range, integer?).  The ranges are the rig checks' (pipeline.inputs.rig_checks).
_NUMBERS = {"width": (IMAGE_PX, True), "height": (IMAGE_PX, True), "fx": (FOCAL_PX, False),
            "baseline": (BASELINE_M, False)}


def _check_numbers(rows: pd.DataFrame, path: Path) -> None:
    """Refuse an impossible number (a negative height, a baseline of 1e-12 m, text) naming the row
    and column: later stages would otherwise fail deep inside h5py or numpy."""
    for column, ((low, high), integer) in _NUMBERS.items():
        values = pd.to_numeric(rows[column], errors="coerce")
        bad = values.isna() | (values < low) | (values > high)
        if integer:
            bad |= values.notna() & (values != values.round())
        if bad.any():
            i = int(bad.to_numpy().argmax())
            kind = "an integer" if integer else "a number"
            raise ManifestError(f"{path}: row {i} ({rows['frame_id'].iloc[i]}) column {column}: "
                                f"{_as_written(rows[column].iloc[i])} is not {kind} within {low}..{high}")
        rows[column] = values.astype(int) if integer else values.astype(float)


def _as_written(value: object) -> str:
    """A CSV cell as the file has it: -3, inf, 'abc' (numpy scalars print as np.int64(-3) in a repr)."""
    if isinstance(value, np.generic):
        value = value.item()
    return repr(value) if isinstance(value, str) else str(value)


def _validate_rows(rows: pd.DataFrame, root: Path, path: Path) -> None:
    _check_numbers(rows, path)
    for i, row in enumerate(rows.itertuples(index=False)):
        if row.layout not in LAYOUTS:
            raise ManifestError(f"{path}: row {i} ({row.frame_id}): unknown layout {row.layout!r}")
        if row.split not in SPLITS:
            raise ManifestError(f"{path}: row {i} ({row.frame_id}): unknown split {row.split!r}")
        for column in ("left", "right", "calib", "gt"):
            value = getattr(row, column)
            if column == "gt" and not value:
                continue
            try:
                resolve_inside(root, value)
            except FrameError as exc:
                raise ManifestError(f"{path}: row {i} ({row.frame_id}) column {column}: {exc}") from None
    if rows["frame_id"].duplicated().any():
        dup = rows["frame_id"][rows["frame_id"].duplicated()].iloc[0]
        raise ManifestError(f"{path}: frame id {dup} appears twice")


def _from_split_files(root: Path, records: list[FrameRecord], split_files) -> tuple[list, dict, list]:
    """Keep the frames the split files list, in file order; unknown entries become skips."""
    by_key = {(rec.folder, int(rec.frame)): rec for rec in records}
    out, split_of, skipped = [], {}, []
    for split, file in split_files:
        for folder, index, side, lineno in parse_split_file(file):
            where = f"{file}:{lineno}"
            if os.path.isabs(folder) or ".." in Path(folder).parts:
                raise ManifestError(f"{where}: folder {folder!r} escapes the KITTI root {root}")
            # odometry sequences are named `09` on disk and `9` in monodepth2's split files: accept both
            rec = by_key.get((str(int(folder)) if folder.isdigit() else folder, index))
            if rec is None:
                skipped.append((where, f"frame {folder} {index} is not in the root (or was skipped)"))
                continue
            if side == "r":
                rec = replace(rec, frame_id=f"{rec.frame_id}_r", side="r")
            if rec.frame_id in split_of:
                if split_of[rec.frame_id] != split:
                    raise ManifestError(f"{where}: frame {rec.frame_id} is listed in two splits "
                                        f"({split_of[rec.frame_id]} and {split})")
                skipped.append((where, f"frame {rec.frame_id} listed twice"))
                continue
            split_of[rec.frame_id] = split
            out.append(rec)
    return out, split_of, skipped
