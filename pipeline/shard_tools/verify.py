"""`qseg-pipeline verify`: is a shard intact, does it follow the layout, does its index match it.

This module is about the file format itself, so, unlike the rest of qseg, it opens shards with
h5py directly: it must look at files `pipeline.shards.store.ShardReader` rightly refuses (incomplete,
unknown schema) and read every byte of every dataset.  `index.json` is read with
`pipeline.shards.store.read_index`.

Checks, per shard: it opens (HDF5 signature, not truncated); schema version known; completion
flag set; the datasets of the layout exist with their dtype and shape and the stock filters
(gzip, shuffle, fletcher32); every dataset reads fully (fletcher32 turns a flipped byte into a
read error, which is reported with the frames it hits); per-frame offsets start at 0, never
decrease and end at the node count; then per frame (`pipeline.shard_tools.verify_tree`) coordinates and
values in range, the tree structure, leaves tiling the image once, the decode equal to /label on
valid pixels, and the count rows that `stats` reads equal to what the map and tree give.
Per directory: `index.json` lists exactly the shard files, with their frame counts, splits,
sha256 and the run's config hash and size; before a split run is merged, its index parts do, and
every part a task with a shard group writes is there, all of one run (`pipeline.shards.parts`).

Every problem is a `Problem(shard, frame, dataset, message)`; nothing stops at the first one.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

import h5py
import numpy as np

from labels.quadtree import QuadtreeLevel
from pipeline.base.io_utils import sha256_file
from pipeline.shards.layout import (DEPTH_DATASET, FILTERS, FRAME_DATASETS, LEVEL_DATASETS, REQUIRED_ATTRS,
                                   SCHEMA_VERSION, frame_shape, level_group, surface_size)
from pipeline.shards.store import INDEX_NAME, ShardError, read_index
from pipeline.shards.parts import PART_PATTERN, missing_parts, missing_text, parse_part_name
from pipeline.inputs.splits import SPLITS
from pipeline.shard_tools.verify_tree import check_counts, check_decode, check_node_values, check_structure, check_tiling

__all__ = ["KNOWN_SCHEMAS", "Problem", "VerifyReport", "verify_shard", "verify_index", "verify_paths"]

KNOWN_SCHEMAS = (SCHEMA_VERSION,)
HDF5_SIGNATURE = b"\x89HDF\r\n\x1a\n"
ALLOWED_FILTERS = set(FILTERS)
READ_BLOCK_BYTES = 64 << 20  # read big datasets in pieces of about this size, whole chunks each


@dataclass(frozen=True)
class Problem:
    """One thing wrong: where (shard file, frame id or '', dataset or attribute or '') and what."""

    shard: str
    frame: str
    dataset: str
    message: str

    def __str__(self) -> str:
        where = " ".join(x for x in (self.shard, f"frame {self.frame}" if self.frame else "",
                                     self.dataset and f"[{self.dataset}]") if x)
        return f"{where}: {self.message}"


@dataclass
class VerifyReport:
    """The outcome of `verify_paths`: shards and frames checked, and every problem found."""

    shards: int = 0
    frames: int = 0
    problems: list[Problem] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # facts worth a line that are not problems

    @property
    def ok(self) -> bool:
        return not self.problems


def _signature_found(path: Path) -> bool:
    # HDF5 allows a user block of 512, 1024, 2048 ... bytes before the superblock
    with open(path, "rb") as f:
        for offset in (0, 512, 1024, 2048, 4096):
            f.seek(offset)
            if f.read(8) == HDF5_SIGNATURE:
                return True
    return False


def _open_problem(path: Path, err: OSError) -> str:
    text = str(err)
    m = re.search(r"truncated file: eof = (\d+).*stored_eof = (\d+)", text)
    if m:
        return f"truncated file: {m.group(1)} bytes on disk, the superblock says {m.group(2)}"
    return f"cannot open as HDF5 ({text})"


class _ShardCheck:
    """The checks of one open shard; `problems` collects what they find."""

    def __init__(self, path: Path, f: h5py.File) -> None:
        self.path, self.f, self.name = path, f, str(path)
        self.problems: list[Problem] = []
        self.frame_ids: list[str] = []
        self.unreadable: set[str] = set()

    def add(self, dataset: str, message: str, frame: str = "") -> None:
        self.problems.append(Problem(self.name, frame, dataset, message))

    def attrs(self) -> bool:
        """Root attributes; False when the shard is of a schema this qseg does not know."""
        a = self.f.attrs
        version = a.get("schema_version")
        version = version.item() if isinstance(version, np.generic) else version
        if not isinstance(version, int) or version not in KNOWN_SCHEMAS:
            self.add("schema_version",
                     f"unknown schema_version {version!r} (this qseg reads {list(KNOWN_SCHEMAS)})")
            return False
        if int(a.get("complete", 0)) != 1:
            self.add("complete", "completion flag not set (complete=1 missing): the shard was not finished")
        for key in REQUIRED_ATTRS:
            if key not in a:
                self.add(key, "root attribute missing")
        self.n = int(a.get("num_frames", -1))
        self.L = int(a.get("num_levels", -1))
        self.H, self.W = int(a.get("image_height", -1)), int(a.get("image_width", -1))
        return min(self.n, self.L, self.H, self.W) >= 0

    def surface_size(self) -> int:
        """S of /ground_surface: from the shard's labels config (its road knots), else as stored."""
        try:
            config = json.loads(self.f.attrs["config"])
            if "road_knots" in config["labels"]:
                return surface_size(config["labels"])
        except (KeyError, TypeError, ValueError):
            pass
        ds = self.f.get("ground_surface")
        return int(ds.shape[1]) if isinstance(ds, h5py.Dataset) and ds.ndim == 2 else 0

    def layout(self) -> None:
        """The datasets of the layout exist with their dtype and shape."""
        expected = {k: (d, (self.n, *frame_shape(tail, self.H, self.W, self.L, self.surface_size())))
                    for k, (d, tail) in FRAME_DATASETS.items()}
        for level in range(self.L):
            for name, (dtype, _row) in LEVEL_DATASETS.items():  # node counts are checked by offsets()
                expected[f"{level_group(level)}/{name}"] = (dtype, (self.n + 1,) if name == "offsets" else None)
        for name, (dtype, shape) in expected.items():
            ds = self.f.get(name)
            if not isinstance(ds, h5py.Dataset):
                self.add(name, "dataset missing")
                self.unreadable.add(name)
            elif ds.dtype != np.dtype(dtype) or (shape is not None and ds.shape != shape):
                self.add(name, f"{ds.dtype} {ds.shape}, the layout says {dtype} {shape or '(M, ...)'}")
                self.unreadable.add(name)
        depth, (_dtype, shape) = DEPTH_DATASET
        if depth in self.f and self.f[depth].shape != (self.n, *frame_shape(shape, self.H, self.W, self.L)):
            self.add(depth, f"shape {self.f[depth].shape}, the layout says {(self.n, self.H, self.W)}")

    def read_all(self) -> None:
        """Read every dataset in the file completely, chunk-aligned pieces at a time."""
        datasets: list[tuple[str, h5py.Dataset]] = []
        self.f.visititems(lambda name, obj: datasets.append((name, obj)) if isinstance(obj, h5py.Dataset)
                          else None)
        for name, ds in datasets:
            self._filters(name, ds)
            if ds.shape == () or ds.size == 0:
                continue
            row_bytes = max(1, ds.dtype.itemsize * int(np.prod(ds.shape[1:])))
            step = ds.chunks[0] if ds.chunks else ds.shape[0]
            step *= max(1, READ_BLOCK_BYTES // (row_bytes * step))
            for a in range(0, ds.shape[0], step):
                try:
                    ds[a:a + step]
                except OSError as err:
                    self.unreadable.add(name)
                    self._bad_rows(name, ds, a, min(a + step, ds.shape[0]), err)

    def _bad_rows(self, name: str, ds: h5py.Dataset, a: int, b: int, err: OSError) -> None:
        # narrow down to single chunks so that the report names the frames hit
        chunk = ds.chunks[0] if ds.chunks else b - a
        for c in range(a, b, chunk):
            try:
                ds[c:min(c + chunk, b)]
            except OSError:
                end = min(c + chunk, b)
                rows = f"row {c}" if end - c == 1 else f"rows {c}..{end - 1}"
                reason = str(err)
                if "filter returned failure" in reason or "checksum" in reason.lower():
                    reason = "the fletcher32 checksum or the gzip stream fails: its stored bytes changed"
                self.add(name, f"{rows} unreadable: {reason}", self._frames_of_rows(name, c, end))

    def _frames_of_rows(self, name: str, a: int, b: int) -> str:
        if name.startswith("quadtree/"):
            try:
                off = self.f[name.rsplit("/", 1)[0] + "/offsets"][:]
            except (OSError, KeyError):
                return ""
            first, last = np.searchsorted(off, a, "right") - 1, np.searchsorted(off, b - 1, "right") - 1
        elif name.split("/")[0] in FRAME_DATASETS or name == DEPTH_DATASET[0]:
            first, last = a, b - 1
        else:
            return ""
        ids = self.frame_ids or [f"#{i}" for i in range(self.n)]
        first, last = max(0, int(first)), min(len(ids) - 1, int(last))
        return ids[first] if first == last else f"{ids[first]}..{ids[last]}"

    def _filters(self, name: str, ds: h5py.Dataset) -> None:
        names = _filter_names(ds)
        if set(names) - ALLOWED_FILTERS:
            self.add(name, f"filters {names}: only gzip, shuffle and fletcher32 keep stock HDF5 tools working")
        if "fletcher32" not in names and ds.size:
            self.add(name, "no fletcher32 checksum filter")

    def offsets(self) -> dict[int, np.ndarray]:
        """Per level the (N+1,) offsets, checked: start 0, never decrease, end at the node count.
        Levels whose offsets or nodes are unusable are left out (already reported)."""
        good: dict[int, np.ndarray] = {}
        for level in range(self.L):
            g = level_group(level)
            if {f"{g}/offsets", f"{g}/yx", f"{g}/value"} & self.unreadable:
                continue
            off = self.f[f"{g}/offsets"][:]
            m, mv = self.f[f"{g}/yx"].shape[0], self.f[f"{g}/value"].shape[0]
            drops = np.flatnonzero(np.diff(off) < 0)
            if m != mv:
                self.add(f"{g}/value", f"{mv} values for {m} coordinates")
            elif off[0] != 0 or off[-1] != m:
                self.add(f"{g}/offsets", f"run from {off[0]} to {off[-1]}, must run from 0 to the node count {m}")
            elif drops.size:
                self.add(f"{g}/offsets", f"decrease after frame {drops[0]}", self._id(int(drops[0])))
            else:
                good[level] = off
        return good

    def _id(self, i: int) -> str:
        return self.frame_ids[i] if i < len(self.frame_ids) else f"#{i}"

    def frames(self, offsets: dict[int, np.ndarray]) -> None:
        """The per-frame checks of `pipeline.shard_tools.verify_tree`, on every frame whose data is readable."""
        if len(offsets) != self.L or {"class_count", "level_nodes", "level_leaves",
                                      "level_leaf_area"} & self.unreadable or "label" not in self.f:
            return  # already reported: a broken level or dataset would only repeat itself per frame
        f = self.f
        nodes = {lv: (f[f"{level_group(lv)}/yx"][:].astype(np.int32), f[f"{level_group(lv)}/value"][:])
                 for lv in offsets}
        small = {k: f[k][:] for k in ("class_count", "level_nodes", "level_leaves", "level_leaf_area")}
        splits = f["split"][:] if "split" not in self.unreadable else None
        for i in range(self.n):
            levels = [QuadtreeLevel(lv, nodes[lv][0][offsets[lv][i]:offsets[lv][i + 1]],
                                    nodes[lv][1][offsets[lv][i]:offsets[lv][i + 1]])
                      for lv in range(self.L - 1, -1, -1)]
            try:
                label = f["label"][i]
            except OSError:
                continue  # its chunk is corrupt: reported by read_all with this frame's id
            found = check_node_values(levels, self.H, self.W)
            if not found:
                found = check_structure(levels, self.H, self.W) + check_tiling(levels, self.H, self.W)
                found += check_decode(levels, label)
            found += check_counts(levels, label, small["class_count"][i], small["level_nodes"][i],
                                  small["level_leaves"][i], small["level_leaf_area"][i])
            if splits is not None and splits[i].decode(errors="replace") not in SPLITS:
                found.append(("split", f"{splits[i]!r} is not one of {sorted(SPLITS)}"))
            for dataset, message in found:
                self.add(dataset, message, self._id(i))


def _filter_names(ds: h5py.Dataset) -> list[str]:
    """Names of the filters in a dataset's pipeline, from its creation property list."""
    plist = ds.id.get_create_plist()
    known = {h5py.h5z.FILTER_DEFLATE: "gzip", h5py.h5z.FILTER_SHUFFLE: "shuffle",
             h5py.h5z.FILTER_FLETCHER32: "fletcher32"}
    return [known.get(plist.get_filter(k)[0], f"filter {plist.get_filter(k)[0]}")
            for k in range(plist.get_nfilters())]


def verify_shard(path: str | os.PathLike) -> tuple[list[Problem], dict]:
    """Check one shard file. Returns its problems and its facts for the index check
    (`frames`, `splits` {split: count}, `config_hash`, `image_height`, `image_width`, `num_levels`;
    empty when the file could not be opened)."""
    path = Path(path)
    if not path.is_file():
        return [Problem(str(path), "", "", "no such file")], {}
    if not _signature_found(path):
        return [Problem(str(path), "", "", "not an HDF5 file (no HDF5 signature)")], {}
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        return [Problem(str(path), "", "", _open_problem(path, err))], {}
    with f:
        check = _ShardCheck(path, f)
        if not check.attrs():
            return check.problems, {}
        check.layout()
        try:
            check.frame_ids = [s.decode(errors="replace") for s in f["frame_id"][:]]
        except (OSError, KeyError, ValueError):
            pass  # reported by layout / read_all; frames are then named by index
        check.read_all()
        check.frames(check.offsets())
        facts = {"frames": check.n, "config_hash": _text(f.attrs.get("config_hash")),
                 "image_height": check.H, "image_width": check.W, "num_levels": check.L}
        if "split" not in check.unreadable:
            values, counts = np.unique(f["split"][:], return_counts=True)
            facts["splits"] = {v.decode(errors="replace"): int(c) for v, c in zip(values, counts)}
    return check.problems, facts


def _text(value) -> str | None:
    return value.decode() if isinstance(value, bytes) else (None if value is None else str(value))


# PART_PATTERN: a split run's parts (`labels --num-shards M --shard-index I`), pipeline.shards.parts


def index_files(directory: Path) -> tuple[list[str], str]:
    """The index files to check a directory against, and a note for the report ('' when none is due):
    index.json when there is one; else a split run's parts that `qseg-pipeline index` has not merged."""
    if (directory / INDEX_NAME).exists():
        return [INDEX_NAME], ""
    parts = sorted(p.name for p in directory.glob(PART_PATTERN))
    if not parts:
        return [INDEX_NAME], ""
    return parts, (f"{directory}: no {INDEX_NAME} yet; checked against the {len(parts)} part(s) of a split run "
                   f"({', '.join(parts[:3])}{', ...' if len(parts) > 3 else ''}); "
                   f"`qseg-pipeline index {directory}` merges them once every task is done")


def _check_entries(directory: Path, where: str, index: dict, facts: dict[str, dict]) -> list[Problem]:
    """The shards one index (or index part) lists, against the files and their verify_shard facts."""
    problems: list[Problem] = []

    def add(dataset: str, message: str) -> None:
        problems.append(Problem(where, "", dataset, message))

    entries = {e.get("file"): e for e in index.get("shards", []) if isinstance(e, dict)}
    for name, entry in sorted(entries.items()):
        path = directory / str(name)
        if not path.is_file():
            add(str(name), "listed in the index but missing")
            continue
        fact = facts.get(name, {})
        if fact and entry.get("frames") != fact["frames"]:
            add(name, f"index says {entry.get('frames')} frames, the file has {fact['frames']}")
        if fact.get("splits") is not None and entry.get("splits") != fact["splits"]:
            add(name, f"index says splits {entry.get('splits')}, the file has {fact['splits']}")
        digest = sha256_file(path)
        if entry.get("sha256") != digest:
            add(name, f"sha256 {entry.get('sha256')} in the index, the file has {digest}")
        for key in ("config_hash", "image_height", "image_width", "num_levels"):
            if fact and key in index and index[key] != fact[key]:
                add(name, f"{key} {fact[key]!r} differs from the index's {index[key]!r}")
    total = sum(int(e.get("frames", 0)) for e in entries.values())
    if "num_frames" not in index and Path(where).match(PART_PATTERN):
        # Parts written before the writer recorded the field: nothing is wrong with the shards.
        add("num_frames", f"missing, the shards listed hold {total}: a part written before qseg recorded it "
                          "(rerunning the task rewrites the part and keeps its shards; `qseg-pipeline index` "
                          "merges it as it is)")
    elif index.get("num_frames") != total:
        add("num_frames", f"{index.get('num_frames')}, the shards listed hold {total}")
    return problems


_SAME_RUN = ("config_hash", "manifest_hash", "num_shards", "num_groups")  # what `qseg-pipeline index` compares


def _parts_problems(directory: Path, parts: dict[str, dict]) -> list[Problem]:
    """What keeps `qseg-pipeline index` from merging the readable parts `parts` (file name -> part):
    parts of two runs (a key of _SAME_RUN differs), and the parts of tasks that got a shard group but
    have not written theirs (one line each, or a count and the first few names)."""
    if not parts:
        return []
    problems: list[Problem] = []
    (first_name, first), *others = sorted(parts.items(), key=lambda kv: parse_part_name(kv[0]) or (0, 0))
    for name, part in others:
        for key in _SAME_RUN:
            if part.get(key) != first.get(key):
                problems.append(Problem(str(directory / name), "", key,
                                        f"{part.get(key)!r}, {first_name} has {first.get(key)!r}: parts of two "
                                        "runs, which `qseg-pipeline index` refuses to merge"))
    m, groups = first.get("num_shards"), first.get("num_groups")
    if problems or not isinstance(m, int) or not isinstance(groups, int):
        return problems  # which parts are due is not known (older parts lack num_groups)
    have = {part.get("shard_index") for part in parts.values()}
    missing = missing_parts(have, m, groups)
    rerun = "the task `labels ... --num-shards {m} --shard-index {i}` has not finished (or not run)"
    if len(missing) <= 3:
        return [Problem(str(directory / name), "", "", "index part missing: "
                        + rerun.format(m=m, i=parse_part_name(name)[0])) for name in missing]
    return [Problem(str(directory), "", "", f"{missing_text(missing)}: their tasks have not finished (or not run)")]


def verify_index(directory: Path, facts: dict[str, dict], names: list[str] | None = None) -> list[Problem]:
    """Compare DIR/index.json (or, before `qseg-pipeline index`, a split run's index parts) with the
    shard files found there (`facts`: file name -> verify_shard facts); `names`: the index files to
    read, as `index_files` lists them (looked up when not given).  Parts are also checked the way
    the merge checks them: a part of another run, or a missing part of a task that got a group, is a
    problem (verify never says OK where `qseg-pipeline index` refuses)."""
    names = index_files(directory)[0] if names is None else names
    problems: list[Problem] = []
    listed: set[str] = set()
    unreadable = False
    parts: dict[str, dict] = {}
    for name in names:
        where = str(directory / name)
        try:
            index = read_index(directory, name)
        except ShardError as err:
            problems.append(Problem(where, "", "", str(err).removeprefix(f"{where}: ")))
            unreadable = True
            continue
        listed |= {e.get("file") for e in index.get("shards", []) if isinstance(e, dict)}
        problems += _check_entries(directory, where, index, facts)
        if parse_part_name(name):
            parts[name] = index
    if not unreadable:
        problems += _parts_problems(directory, parts)
    if unreadable and len(names) == 1:
        return problems  # the one index is unreadable: listing every file as unlisted says nothing more
    where = str(directory / names[0]) if len(names) == 1 else f"{directory}/{PART_PATTERN}"
    problems[:0] = [Problem(where, "", name, "shard file not listed in the index")
                    for name in sorted(set(facts) - listed)]
    return problems


def verify_paths(paths: Iterable[str | os.PathLike],
                 progress: Callable[[Path], None] | None = None) -> VerifyReport:
    """Verify shard files and directories of shards (each directory with its index.json).

    `progress(path)` is called before each shard (for a progress bar)."""
    report = VerifyReport()
    for inp in paths:
        inp = Path(inp)
        files = sorted(p for p in inp.glob("*.h5") if not p.name.startswith(".")) if inp.is_dir() else [inp]
        if inp.is_dir() and not files:
            report.problems.append(Problem(str(inp), "", "", "directory holds no shard files (*.h5)"))
            continue
        facts = {}
        for file in files:
            if progress:
                progress(file)
            problems, fact = verify_shard(file)
            report.problems += problems
            report.shards += 1
            report.frames += fact.get("frames", 0)
            facts[file.name] = fact
        if inp.is_dir():
            names, note = index_files(inp)
            report.problems += verify_index(inp, facts, names)
            if note:
                report.notes.append(note)
    return report
