"""The shard layout as data: the one table that the writer (`pipeline.shards.store`), `verify`
(`pipeline.shard_tools.verify`) and `inspect` read (the prose is docs/SHARDS.md).

A shard holds N frames of one image size H x W and L quadtree levels.  Per-frame datasets have the
frame axis first; a shape entry "H", "W" or "L" stands for that size, "S" for the length of the road surface's
coefficients (`surface_size`).  The quadtree of level l is
the group `quadtree/q{l}` with `yx` (M, 2) and `value` (M,) node rows of all frames and `offsets`
(N + 1,) into them.  Pure data: no h5py here.
"""

from __future__ import annotations

__all__ = ["SCHEMA_VERSION", "STRING_DTYPE", "IMAGE_DATASETS", "DEPTH_DATASET", "ROW_DATASETS",
           "FRAME_DATASETS", "META_DATASETS", "LEVEL_DATASETS", "level_group", "FILTERS", "REQUIRED_ATTRS", "JSON_ATTRS",
           "frame_shape", "surface_size"]

SCHEMA_VERSION = 1
STRING_DTYPE = "S64"  # frame_id, drive, split: ASCII, at most 64 bytes

# name: (dtype, per-frame shape).  One frame per chunk, written in this order.
IMAGE_DATASETS = {
    "image": ("uint8", ("H", "W", 3)),   # RGB of the (cropped) left view
    "label": ("uint8", ("H", "W")),      # 0..3 class, 255 ignore (labels.classes)
}
DEPTH_DATASET = ("depth", ("float16", ("H", "W")))  # metres; only with --store-depth
# The small per-frame rows, in the order the writer creates them (the order is part of the bytes).
ROW_DATASETS = {
    "frame_id": (STRING_DTYPE, ()), "drive": (STRING_DTYPE, ()), "split": (STRING_DTYPE, ()),
    "calib": ("float64", (5,)),          # fx, fy, cx, cy [px], baseline [m] of the stored image
    "crop": ("int32", (4,)),             # x0, y0, w, h [px] of the kept window in the original
    "orig_size": ("int32", (2,)),        # W, H of the original image
    "ground_plane": ("float64", (4,)),   # n_x, n_y, n_z, d (n.X + d = 0, metres, camera y down)
    "ground_surface": ("float64", ("S",)),  # road profile heights at the config's road_knots, roll, camber
    "ground_source": ("uint8", ()),      # 0 road surface, 1 rig prior, 2 plane (labels.road)
    "class_count": ("int64", (5,)),      # pixels of classes 0..3 and ignore
    "level_nodes": ("int32", ("L",)), "level_leaves": ("int32", ("L",)),
    "level_leaf_area": ("int64", ("L",)),  # pixels covered by each level's leaves
}
FRAME_DATASETS = {**IMAGE_DATASETS, **ROW_DATASETS}
# The per-frame metadata rows (what `inspect --frame` shows and ShardReader.read_meta returns).
META_DATASETS = ("frame_id", "drive", "split", "calib", "crop", "orig_size", "ground_plane", "ground_surface",
                 "ground_source")
# Per level group quadtree/q{l}: name: (dtype, row shape); offsets has N + 1 rows (frame i's nodes
# are rows offsets[i]:offsets[i + 1] of yx and value), yx and value one row per node.
LEVEL_DATASETS = {"offsets": ("int64", ()), "yx": ("int16", (2,)), "value": ("uint8", ())}

# The only HDF5 filters used (stock in every HDF5 build, so h5dump & co. read every shard).
FILTERS = ("gzip", "shuffle", "fletcher32")

REQUIRED_ATTRS = ("schema_version", "num_frames", "num_levels", "image_height", "image_width", "config",
                  "config_hash", "manifest_hash", "qseg_version", "class_names", "class_colors")
JSON_ATTRS = ("class_names", "class_colors", "config", "failures", "depth_scores", "depth_confidence",
              "input_files")  # stored as JSON text


def level_group(level: int) -> str:
    """The HDF5 group of quadtree level l."""
    return f"quadtree/q{level}"


def surface_size(labels_config: dict) -> int:
    """S, the length of a frame's `ground_surface` row: the labels config's road knots + roll + camber."""
    return len(labels_config.get("road_knots", ())) + 2


def frame_shape(shape: tuple, height: int, width: int, num_levels: int, surface: int = 0) -> tuple[int, ...]:
    """A table shape with "H", "W", "L", "S" replaced by the shard's sizes (S: `surface_size`)."""
    size = {"H": height, "W": width, "L": num_levels, "S": surface}
    return tuple(size.get(s, s) if isinstance(s, str) else s for s in shape)
