"""Per-level HDF5 shards: the writer, the lazy reader and `index.json` (layout: docs/SHARDS.md).

This is the only module that imports h5py for shards.  A shard is written under a temporary name
(`pipeline.base.io_utils.atomic_path`), its root attribute `complete = 1` is set last, and it is renamed
into place only after it is closed; so a file named `shard-*.h5` without `complete` cannot exist
unless someone else wrote it, and the reader refuses one.

Determinism: datasets are written in frame order with fixed chunk shapes, fixed gzip level and no
timestamps, so the same frames give byte-identical datasets whichever process computed them.
"""

from __future__ import annotations

import dataclasses
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pandas as pd

from labels.quadtree import CLASS_COLORS, CLASS_NAMES, QuadtreeLevel, class_counts, level_counts
from pipeline import __version__
from pipeline.base.errors import PipelineError
from pipeline.base.io_utils import atomic_path, canonical_json, sha256_file
from pipeline.shards.codec import encode_chunk
from pipeline.shards.guarded_file import GuardedFile
from pipeline.shards.layout import (DEPTH_DATASET, IMAGE_DATASETS, JSON_ATTRS, META_DATASETS, ROW_DATASETS,
                                   SCHEMA_VERSION, STRING_DTYPE, frame_shape, level_group, surface_size)

__all__ = [
    "SCHEMA_VERSION", "INDEX_NAME", "IMAGE_GZIP_LEVEL", "ShardError", "LabelledFrame", "ShardWriter", "ShardReader",
    "encode_frame", "check_image_gzip",
    "shard_name", "shard_status", "index_entry", "read_index", "write_index",
]

INDEX_NAME = "index.json"
# Fixed gzip levels (fixed for determinism).  The image is the one big, noisy array and is stored
# without deflate by default: on real KITTI frames deflate (even level 1) costs ~35 ms per frame,
# more than the rest of the label stage, and saves only ~25% of 1.28 MB (benchmarks/bench_labels.py;
# `--image-gzip N` trades that time for the bytes).  The per-frame maps (label, depth) use level 3:
# on real frames level 6 costs ~7 ms per map for ~5 KB less (level 9: ~75 ms).  The quadtree and
# the small datasets, written once per shard, use 6.
IMAGE_GZIP_LEVEL: int | None = None  # None: the image has the fletcher32 filter only
MAP_GZIP_LEVEL = 3
GZIP_LEVEL = 6
SMALL_CHUNK = 4096     # frames per chunk of the small per-frame datasets
NODE_CHUNK = 1 << 16   # nodes per chunk of the quadtree datasets


class ShardError(PipelineError, ValueError):
    """A shard or index that is missing, incomplete or does not follow the layout (names the file)."""


def shard_name(group: int) -> str:
    """File name of shard group g: it holds manifest frames [g*K, (g+1)*K)."""
    return f"shard-{group:05d}.h5"


@dataclass(frozen=True)
class LabelledFrame:
    """Everything the shard stores for one frame.

    image (H, W, 3) uint8 RGB (cropped left view); label (H, W) uint8 (0..3, 255 ignore);
    levels: compile_quadtree(label), coarse to fine; calib (5,) fx, fy, cx, cy [px], baseline [m];
    crop (4,) x0, y0, w, h [px]; orig_size (2,) W, H; ground_plane (4,) n_x, n_y, n_z, d (n.X + d = 0,
    metres, camera frame y down); ground_surface (S,) the road surface's coefficients (labels.road:
    profile heights at the config's road_knots, roll, camber); ground_source 0 surface / 1 prior /
    2 plane; depth (H, W) metres or None.
    """

    frame_id: str
    drive: str
    split: str
    image: np.ndarray
    label: np.ndarray
    levels: list[QuadtreeLevel]
    calib: np.ndarray
    crop: np.ndarray
    orig_size: np.ndarray
    ground_plane: np.ndarray
    ground_surface: np.ndarray
    ground_source: int
    depth: np.ndarray | None = None
    chunks: dict[str, bytes] | None = None  # encode_frame: the big arrays' stored chunk bytes
    image_gzip: int | None = None  # encode_frame: the gzip level the image chunk was encoded with


def check_image_gzip(level: int | None) -> int | None:
    """The image's gzip level: None (no deflate) or 1..9; ShardError names a bad value."""
    if level is not None and (isinstance(level, bool) or level not in range(1, 10)):
        raise ShardError(f"image gzip level {level!r}: must be 1..9, or None for no deflate")
    return level


def encode_frame(frame: LabelledFrame, store_depth: bool, image_gzip: int | None = IMAGE_GZIP_LEVEL) -> LabelledFrame:
    """The frame with its image, label (and depth) chunks encoded for the shard (see pipeline.shards.codec).

    image_gzip: the image's gzip level, None for no deflate (must match the ShardWriter's).
    Workers call this so that the writing process only copies bytes; the arrays stay in the frame.
    """
    chunks = {"image": encode_chunk(frame.image, check_image_gzip(image_gzip)),
              "label": encode_chunk(frame.label, MAP_GZIP_LEVEL)}
    if store_depth:
        if frame.depth is None:
            raise ShardError(f"{frame.frame_id}: --store-depth is on but the frame has no depth")
        chunks["depth"] = encode_chunk(frame.depth.astype(DEPTH_DATASET[1][0]), MAP_GZIP_LEVEL)
    return dataclasses.replace(frame, chunks=chunks, image_gzip=image_gzip)


def _ascii(value: str, what: str) -> bytes:
    try:
        raw = value.encode("ascii")
    except UnicodeEncodeError:
        raise ShardError(f"{what} {value!r} is not ASCII") from None
    if len(raw) > 64:
        raise ShardError(f"{what} {value!r} is longer than 64 bytes")
    return raw


def _filters(chunks: tuple[int, ...], level: int | None = GZIP_LEVEL) -> dict[str, Any]:
    """h5py dataset options: gzip(level) + shuffle + fletcher32, or fletcher32 alone (level None)."""
    if level is None:
        return dict(chunks=chunks, fletcher32=True)
    return dict(chunks=chunks, compression="gzip", compression_opts=level, shuffle=True, fletcher32=True)


@dataclass
class _Columns:
    """The small per-frame rows and quadtree nodes, kept in memory until the shard is closed."""

    rows: dict[str, list] = field(default_factory=dict)
    nodes: dict[int, list[QuadtreeLevel]] = field(default_factory=dict)

    def add(self, name: str, value: Any) -> None:
        self.rows.setdefault(name, []).append(value)


class ShardWriter:
    """Write one shard: `with ShardWriter(path, ...) as w: w.add(frame)`; renamed into place on success.

    height, width: the cropped image size; num_levels: L; attrs: root attributes of the run
    (config, config_hash, manifest_hash, depth_backend); store_depth adds /depth (float16 metres);
    image_gzip: /image's gzip level, None for no deflate (fletcher32 only).
    """

    def __init__(self, path: str | os.PathLike, *, height: int, width: int, num_levels: int,
                 attrs: dict[str, Any], store_depth: bool = False,
                 image_gzip: int | None = IMAGE_GZIP_LEVEL) -> None:
        self.path = Path(path)
        self.height, self.width, self.num_levels = height, width, num_levels
        self.attrs = dict(attrs)
        self.store_depth = store_depth
        self.image_gzip = check_image_gzip(image_gzip)
        self._columns = _Columns()
        self._count = 0
        self._atomic = None
        self._file: h5py.File | None = None

    def __enter__(self) -> "ShardWriter":
        self._atomic = atomic_path(self.path)
        tmp = self._atomic.__enter__()
        self._raw = GuardedFile(tmp)  # a full disk is kept from HDF5 (pipeline.shards.guarded_file)
        self._file = h5py.File(self._raw, "w", track_order=False)
        big = dict(IMAGE_DATASETS)
        if self.store_depth:
            big[DEPTH_DATASET[0]] = DEPTH_DATASET[1]
        self._big = {name: frame_shape(shape, self.height, self.width, self.num_levels)
                     for name, (_dtype, shape) in big.items()}
        for name, shape in self._big.items():
            dtype = big[name][0]
            level = self.image_gzip if name == "image" else MAP_GZIP_LEVEL
            self._file.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                                      **_filters((1, *shape), level))
        return self

    def add(self, frame: LabelledFrame) -> None:
        """Append one frame (shapes checked against the shard's size and level count)."""
        h, w = self.height, self.width
        if frame.image.shape != (h, w, 3) or frame.label.shape != (h, w):
            raise ShardError(f"{frame.frame_id}: image {frame.image.shape} / label {frame.label.shape} "
                             f"do not match the shard size {w}x{h}")
        if len(frame.levels) != self.num_levels:
            raise ShardError(f"{frame.frame_id}: {len(frame.levels)} quadtree levels, shard has {self.num_levels}")
        # Always through encode_chunk (here or in a worker): one codec, so the bytes never depend on
        # which process labelled the frame.
        if frame.chunks is not None and frame.image_gzip != self.image_gzip:
            raise ShardError(f"{frame.frame_id}: image encoded with gzip {frame.image_gzip}, "
                             f"the shard's /image has gzip {self.image_gzip}")
        if frame.chunks is None:
            frame = encode_frame(frame, self.store_depth, self.image_gzip)
        chunks = frame.chunks
        missing = set(self._big) - set(chunks)
        if missing:
            raise ShardError(f"{frame.frame_id}: encoded without {sorted(missing)} (store_depth mismatch)")
        for name in self._big:
            ds = self._file[name]
            ds.resize(self._count + 1, axis=0)
            ds.id.write_direct_chunk((self._count,) + (0,) * (ds.ndim - 1), chunks[name])
        self._check_written()
        self._count += 1
        cols = self._columns
        cols.add("frame_id", _ascii(frame.frame_id, "frame_id"))
        cols.add("drive", _ascii(frame.drive, "drive"))
        cols.add("split", _ascii(frame.split, "split"))
        for name in ("calib", "crop", "orig_size", "ground_plane", "ground_surface"):
            cols.add(name, np.asarray(getattr(frame, name)))
        cols.add("ground_source", int(frame.ground_source))
        cols.add("class_count", class_counts(frame.label))
        nodes, leaves, area = level_counts(frame.levels)
        cols.add("level_nodes", nodes)
        cols.add("level_leaves", leaves)
        cols.add("level_leaf_area", area)
        for lv in frame.levels:
            cols.nodes.setdefault(lv.level, []).append(lv)

    def _labels_config(self) -> dict:
        config = self.attrs.get("config")
        config = json.loads(config) if isinstance(config, str) else config
        return config.get("labels", {}) if isinstance(config, dict) else {}

    def _write_small(self) -> None:
        n, L = self._count, self.num_levels
        rows = self._columns.rows.get("ground_surface")
        surface = len(rows[0]) if rows else surface_size(self._labels_config())
        for name, (dtype, shape) in ROW_DATASETS.items():
            tail = frame_shape(shape, self.height, self.width, L, surface)
            rows = self._columns.rows.get(name, [])
            data = np.array(rows, dtype=dtype).reshape(n, *tail)
            self._file.create_dataset(name, data=data, maxshape=(None, *tail),
                                      **_filters((min(max(n, 1), SMALL_CHUNK), *tail)))
        group = self._file.create_group("quadtree", track_order=False)
        for level in range(L - 1, -1, -1):
            self._write_level(group.create_group(f"q{level}", track_order=False), level)

    def _write_level(self, group: h5py.Group, level: int) -> None:
        frames = self._columns.nodes.get(level, [])
        sizes = np.array([len(lv) for lv in frames], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        yx = np.concatenate([lv.yx for lv in frames]) if frames else np.zeros((0, 2))
        value = np.concatenate([lv.value for lv in frames]) if frames else np.zeros((0,))
        if yx.size and yx.max() > np.iinfo(np.int16).max:
            raise ShardError(f"{self.path}: level-{level} grid coordinate {int(yx.max())} does not fit int16")
        m = int(offsets[-1])
        # One column per chunk: rows (long runs) and cols (rising runs) compress ~3x better apart
        # than interleaved; a frame's slice still reads one contiguous range of each.
        group.create_dataset("yx", data=yx.astype(np.int16).reshape(m, 2), maxshape=(None, 2),
                             **_filters((min(max(m, 1), NODE_CHUNK), 1)))
        group.create_dataset("value", data=value.astype(np.uint8).reshape(m), maxshape=(None,),
                             **_filters((min(max(m, 1), NODE_CHUNK),)))
        group.create_dataset("offsets", data=offsets, maxshape=(None,),
                             **_filters((min(len(offsets), SMALL_CHUNK),)))

    def _write_attrs(self) -> None:
        attrs = {
            **self.attrs, "schema_version": SCHEMA_VERSION, "qseg_version": __version__,
            "num_frames": self._count, "num_levels": self.num_levels,
            "image_height": self.height, "image_width": self.width,
            "class_names": CLASS_NAMES, "class_colors": CLASS_COLORS,
        }
        for key in sorted(attrs):  # sorted: the same attributes give the same bytes
            value = attrs[key]
            if key in JSON_ATTRS and not isinstance(value, str):
                value = canonical_json(value)
            self._file.attrs[key] = value
        self._file.flush()
        self._file.attrs["complete"] = 1  # last: only a fully written shard carries it

    def __exit__(self, exc_type, exc, tb) -> None:
        failed = None
        if exc_type is None:
            try:
                self._write_small()
                self._write_attrs()
            except BaseException as err:  # the shard must not be renamed into place
                failed = err
        self._file.close()
        self._raw.close()
        if self._raw.error is not None and exc_type is None and failed is None:  # else the error raised says it
            failed = self._write_error()
        if failed is not None:
            self._atomic.__exit__(type(failed), failed, failed.__traceback__)  # deletes the temp file
            raise failed
        # Renames on success; after an error in the `with` body deletes the temp file (which then
        # propagates from the body as usual).
        self._atomic.__exit__(exc_type, exc, tb)

    def _write_error(self) -> OSError:
        """The write error the file recorded, as an OSError naming the shard."""
        err = self._raw.error
        assert err is not None
        return OSError(err.errno, err.strerror or str(err), str(self.path))

    def _check_written(self) -> None:
        """Stop at the first frame whose bytes could not be written (a full disk, a file-size limit)."""
        if self._raw.error is not None:
            raise self._write_error()

    @property
    def num_frames(self) -> int:
        return self._count


def _decode_attr(key: str, value: Any) -> Any:
    if isinstance(value, bytes):
        value = value.decode()
    if key in JSON_ATTRS and isinstance(value, str):
        return json.loads(value)
    if isinstance(value, np.generic):
        return value.item()
    return value


class ShardReader:
    """Read a complete shard.  Lazy: the file opens on first use and again after a fork (each
    DataLoader worker gets its own handle), and the handle is not pickled.
    """

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._file: h5py.File | None = None
        self._pid: int | None = None
        self._offsets: dict[int, np.ndarray] = {}

    def _h5(self) -> h5py.File:
        if self._file is None or self._pid != os.getpid():
            if not self.path.is_file():
                raise ShardError(f"{self.path}: no such shard")
            try:
                f = h5py.File(self.path, "r")
            except OSError as err:
                raise ShardError(f"{self.path}: not a readable HDF5 file ({err})") from None
            if int(f.attrs.get("complete", 0)) != 1:
                f.close()
                raise ShardError(f"{self.path}: incomplete shard (no complete=1 attribute)")
            version = f.attrs.get("schema_version")  # read before close: attrs die with the handle
            if int(version if version is not None else -1) != SCHEMA_VERSION:
                f.close()
                raise ShardError(f"{self.path}: schema_version {version} "
                                 f"is not {SCHEMA_VERSION}")
            self._file, self._pid, self._offsets = f, os.getpid(), {}
        return self._file

    def __getstate__(self) -> dict:
        return {"path": self.path}

    def __setstate__(self, state: dict) -> None:
        self.__init__(state["path"])

    def close(self) -> None:
        if self._file is not None and self._pid == os.getpid():
            self._file.close()
        self._file = None

    def __enter__(self) -> "ShardReader":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return int(self._h5().attrs["num_frames"])

    @property
    def attrs(self) -> dict[str, Any]:
        """Root attributes, JSON ones (config, class_names, class_colors) decoded."""
        return {k: _decode_attr(k, v) for k, v in self._h5().attrs.items()}

    @property
    def num_levels(self) -> int:
        return int(self._h5().attrs["num_levels"])

    @property
    def frame_ids(self) -> list[str]:
        return [s.decode() for s in self._h5()["frame_id"][:]]

    def _index(self, i: int) -> int:
        n = len(self)
        if not -n <= i < n:
            raise IndexError(f"{self.path}: frame {i} out of range (the shard has {n})")
        return i % n

    def read_image(self, i: int) -> np.ndarray:
        """(H, W, 3) uint8 RGB: the cropped left image (the network input)."""
        return self._h5()["image"][self._index(i)]

    def read_label(self, i: int) -> np.ndarray:
        """(H, W) uint8: 0 ground, 1 close, 2 middle, 3 far, 255 ignore."""
        return self._h5()["label"][self._index(i)]

    def read_depth(self, i: int) -> np.ndarray:
        """(H, W) float32 metres, 0 invalid (only in shards written with --store-depth)."""
        f = self._h5()
        if "depth" not in f:
            raise ShardError(f"{self.path}: no depth stored (write with --store-depth)")
        return f["depth"][self._index(i)].astype(np.float32)

    def read_levels(self, i: int) -> list[QuadtreeLevel]:
        """Frame i's quadtree, coarse to fine [Q(L-1) .. Q0]; yx as int32."""
        i, f = self._index(i), self._h5()
        levels = []
        for level in range(self.num_levels - 1, -1, -1):
            group = f[level_group(level)]
            if level not in self._offsets:
                self._offsets[level] = group["offsets"][:]
            a, b = self._offsets[level][i:i + 2]
            levels.append(QuadtreeLevel(level, group["yx"][a:b].astype(np.int32), group["value"][a:b]))
        return levels

    def read_meta(self, i: int) -> dict[str, Any]:
        """Frame i's metadata: frame_id, drive, split (str), calib (5,), crop (4,), orig_size (2,),
        ground_plane (4,), ground_surface (S,) arrays, ground_source (int)."""
        i, f = self._index(i), self._h5()
        meta: dict[str, Any] = {}
        for k in META_DATASETS:
            dtype, shape = ROW_DATASETS[k]
            value = f[k][i]
            meta[k] = value.decode() if dtype == STRING_DTYPE else value if shape else int(value)
        return meta

    def frame_table(self) -> pd.DataFrame:
        """One row per frame from the small datasets only: frame_id, drive, split, ground_source,
        count_<class> and count_ignore (pixels), nodes_q<l>, leaves_q<l>, leaf_area_q<l>, and
        `confidence`, the depth's frame confidence from the `depth_confidence` attribute (NaN in
        shards written before it existed)."""
        f = self._h5()
        table = {k: [s.decode() for s in f[k][:]] for k in ("frame_id", "drive", "split")}
        table["ground_source"] = f["ground_source"][:]
        counts = f["class_count"][:]
        for j, name in enumerate([*CLASS_NAMES, "ignore"]):
            table[f"count_{name}"] = counts[:, j]
        L = self.num_levels
        for key, prefix in (("level_nodes", "nodes"), ("level_leaves", "leaves"), ("level_leaf_area", "leaf_area")):
            data = f[key][:]
            for j in range(L):
                table[f"{prefix}_q{L - 1 - j}"] = data[:, j]
        confidence = {fid: c["confidence"] for fid, c in self.attrs.get("depth_confidence", [])}
        table["confidence"] = np.array([confidence.get(fid, np.nan) for fid in table["frame_id"]], dtype=np.float64)
        return pd.DataFrame(table)


def shard_status(path: str | os.PathLike) -> dict[str, Any] | None:
    """Root attributes of a complete, readable shard, or None (missing, unreadable or incomplete)."""
    try:
        with ShardReader(path) as reader:
            return reader.attrs
    except ShardError:
        return None


def index_entry(path: str | os.PathLike) -> dict[str, Any]:
    """The index.json row of one complete shard: file, bytes (file size), frames, sha256, splits {split: frames}."""
    with ShardReader(path) as reader:
        splits = pd.Series(reader.frame_table()["split"]).value_counts()
        n = len(reader)
    return {"file": Path(path).name, "bytes": Path(path).stat().st_size, "frames": n, "sha256": sha256_file(path),
            "splits": {k: int(splits[k]) for k in sorted(splits.index)}}


def write_index(directory: str | os.PathLike, index: dict[str, Any], name: str = INDEX_NAME) -> Path:
    """Write an index (atomic; pretty JSON with sorted keys) as DIR/name and return its path."""
    path = Path(directory) / name
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(index, indent=1, sort_keys=True) + "\n")
    return path


def read_index(directory: str | os.PathLike, name: str = INDEX_NAME) -> dict[str, Any]:
    """DIR/index.json as a dict (ShardError when it is missing or not a schema-1 index)."""
    path = Path(directory) / name
    try:
        index = json.loads(path.read_text())
    except FileNotFoundError:
        raise ShardError(f"{path}: no index (the labelling run has not finished)") from None
    except json.JSONDecodeError as err:
        raise ShardError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(index, dict) or index.get("schema_version") != SCHEMA_VERSION:
        raise ShardError(f"{path}: not a schema_version {SCHEMA_VERSION} shard index")
    return index
