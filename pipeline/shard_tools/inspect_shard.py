"""`qseg-pipeline inspect`: what a shard holds, and a picture of one of its frames.

`describe` walks the file with h5py (groups, datasets, shapes, dtypes, chunks, filters: facts
about the file format that the reader hides) and takes the decoded root attributes and the frame
list from `pipeline.shards.store.ShardReader`, which also refuses files that are not complete shards of
a known schema with a one-line `ShardError`.

`render_frame` draws one frame like the paper's figures 1-2 (see `figure_size` for the size).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from labels.quadtree import MIXED
from pipeline.base.draw import TITLE_HEIGHT, colourise, draw_quadtree_borders, enlarge, level_panel, tile, titled
from pipeline.base.errors import PipelineError
from labels.road import SOURCE_NAMES
from pipeline.shards.layout import META_DATASETS
from pipeline.shards.store import ShardReader

__all__ = ["InspectError", "describe", "format_description", "describe_frame", "format_frame",
           "find_frame", "render_frame",
           "figure_size", "panel_origin", "FIGURE_COLS", "FIGURE_PAD"]

FIGURE_COLS = 2  # panels per row of the frame picture
FIGURE_PAD = 8   # pixels between and around panels


class InspectError(PipelineError, ValueError):
    """A frame that is not in the shard (the message names it and the shard)."""


def _filters(ds: h5py.Dataset) -> list[str]:
    names = []
    if ds.compression:
        names.append(f"{ds.compression}({ds.compression_opts})" if ds.compression_opts is not None else ds.compression)
    if ds.shuffle:
        names.append("shuffle")
    if ds.fletcher32:
        names.append("fletcher32")
    return names


def describe(path: str | os.PathLike) -> dict[str, Any]:
    """JSON-able description: `file`, `bytes`, `attrs` (decoded; `config` as a dict), `groups`
    (names), `datasets` [{name, shape, dtype, chunks, filters, stored_bytes}], `frames`
    [{index, frame_id, drive, split}]."""
    path = Path(path)
    with ShardReader(path) as reader:
        attrs = reader.attrs  # raises ShardError for a file that is not a complete known shard
        table = reader.frame_table()
    groups, datasets = ["/"], []
    with h5py.File(path, "r") as f:
        def visit(name: str, obj) -> None:
            if isinstance(obj, h5py.Group):
                groups.append(name)
            elif isinstance(obj, h5py.Dataset):
                datasets.append({"name": name, "shape": list(obj.shape), "dtype": str(obj.dtype),
                                 "chunks": list(obj.chunks) if obj.chunks else None,
                                 "filters": _filters(obj), "stored_bytes": int(obj.id.get_storage_size())})
        f.visititems(visit)
    frames = [{"index": i, "frame_id": r.frame_id, "drive": r.drive, "split": r.split}
              for i, r in enumerate(table.itertuples())]
    attrs = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in attrs.items()}
    return {"file": str(path), "bytes": path.stat().st_size, "attrs": attrs, "groups": groups,
            "datasets": datasets, "frames": frames}


def format_description(info: dict[str, Any]) -> str:
    """The readable form of `describe`'s result."""
    lines = [f"{info['file']}  ({info['bytes'] / 1e6:.2f} MB)", "", "root attributes:"]
    for key, value in sorted(info["attrs"].items()):
        if key == "config":
            lines.append("  config:")
            lines += [f"    {line}" for line in json.dumps(value, indent=2, sort_keys=True).splitlines()]
        else:
            lines.append(f"  {key}: {value}")
    lines += ["", "groups: " + ", ".join(info["groups"]), "", "datasets:"]
    width = max(len(d["name"]) for d in info["datasets"]) if info["datasets"] else 0
    for d in info["datasets"]:
        shape = str(tuple(d["shape"]))
        lines.append(f"  {d['name']:<{width}}  {shape:<22} {d['dtype']:<8} chunks={tuple(d['chunks'] or ())} "
                     f"{'+'.join(d['filters'])}  {d['stored_bytes'] / 1e3:.1f} kB")
    lines += ["", f"frames ({len(info['frames'])}):"]
    lines += [f"  {fr['index']:>5}  {fr['frame_id']}  drive={fr['drive']}  split={fr['split']}" for fr in info["frames"]]
    return "\n".join(lines)


def find_frame(reader: ShardReader, frame: str | int) -> int:
    """Index of `frame` in the shard: a frame id, or an index (int or digits) when no id matches."""
    ids = reader.frame_ids
    if isinstance(frame, str) and frame in ids:
        return ids.index(frame)
    if isinstance(frame, int) or (isinstance(frame, str) and frame.lstrip("-").isdigit()):
        i = int(frame)
        if -len(ids) <= i < len(ids):
            return i % len(ids)
    shown = ", ".join(ids[:5]) + (", ..." if len(ids) > 5 else "")
    raise InspectError(f"{reader.path}: no frame {frame!r} (the shard holds {len(ids)}: {shown})")


def describe_frame(path: str | os.PathLike, frame: str | int) -> dict[str, Any]:
    """One frame's metadata (frame_id, drive, split, calib, crop, orig_size, ground_plane,
    ground_surface, ground_source and its name `ground_model`: surface, prior or plane) and its
    per-level `levels` [{level, nodes, leaves, area_fraction}]."""
    with ShardReader(path) as reader:
        i = find_frame(reader, frame)
        meta, levels = reader.read_meta(i), reader.read_levels(i)
        h, w = int(reader.attrs["image_height"]), int(reader.attrs["image_width"])
    out = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in meta.items()}
    out["index"] = i
    if "ground_source" in out:
        out["ground_model"] = SOURCE_NAMES.get(out["ground_source"], "unknown")
    out["levels"] = [{"level": f"Q{lv.level}", "nodes": len(lv),
                      "leaves": int(np.count_nonzero(lv.value != MIXED)),
                      "area_fraction": int(np.count_nonzero(lv.value != MIXED) << (2 * lv.level)) / (h * w)}
                     for lv in levels]
    return out


def format_frame(info: dict[str, Any]) -> str:
    """The readable form of `describe_frame`'s result."""
    lines = [f"frame {info['index']}: {info['frame_id']}"]
    lines += [f"  {k}: {info[k]}" + (f" ({info['ground_model']})" if k == "ground_source" and "ground_model" in info else "")
              for k in META_DATASETS if k != "frame_id" and k in info]
    lines.append("  level  nodes  leaves  area %")
    lines += [f"  {lv['level']:<5} {lv['nodes']:>6} {lv['leaves']:>7} {100 * lv['area_fraction']:>7.2f}"
              for lv in info["levels"]]
    return "\n".join(lines)


def figure_size(height: int, width: int, num_levels: int, scale: int = 1) -> tuple[int, int]:
    """(height, width) in pixels of `render_frame`'s picture for H x W frames with L levels.

    2 + L panels (input, reference map, Q(L-1)..Q0), each (H * scale) x (W * scale) under a
    `TITLE_HEIGHT` = 22 px title, `FIGURE_COLS` = 2 per row, `FIGURE_PAD` = 8 px apart and around:
    rows = 1 + ceil(L / 2); height = rows * (H * scale + 22) + (rows + 1) * 8;
    width = 2 * W * scale + 3 * 8. A 1216 x 352 KITTI frame with 6 levels at scale 1 gives a
    2456 x 1536 picture (width x height); a 640 x 192 synthetic frame 1304 x 896.
    """
    rows = -(-(2 + num_levels) // FIGURE_COLS)
    return (rows * (height * scale + TITLE_HEIGHT) + (rows + 1) * FIGURE_PAD,
            FIGURE_COLS * width * scale + (FIGURE_COLS + 1) * FIGURE_PAD)


def panel_origin(k: int, height: int, width: int, scale: int = 1) -> tuple[int, int]:
    """(y, x) of the top-left pixel of panel k's picture (below its title) in the figure;
    panel 0 is the input, 1 the reference map, 2 + j level j (coarse to fine)."""
    r, c = divmod(k, FIGURE_COLS)
    return (FIGURE_PAD + r * (height * scale + TITLE_HEIGHT + FIGURE_PAD) + TITLE_HEIGHT,
            FIGURE_PAD + c * (width * scale + FIGURE_PAD))


def render_frame(path: str | os.PathLike, frame: str | int, scale: int = 1) -> np.ndarray:
    """The picture of one frame as `figure_size(H, W, L, scale)` uint8 RGB.

    Panels, row by row: the input image; the reference map in the class colours with the borders
    of the quadtree's leaves (blue, cells of at least 4 px on screen); then per level Q(L-1)..Q0
    what that level decides: its leaves in their class colours, its mixed nodes white (left to the
    finer levels), the area coarser levels decided dimmed, the level's cells outlined. `scale`
    (integer >= 1) enlarges every panel by nearest neighbour, for small frames.
    """
    if not (isinstance(scale, int) and scale >= 1):
        raise InspectError(f"scale must be an integer >= 1, got {scale!r}")
    with ShardReader(path) as reader:
        i = find_frame(reader, frame)
        image, label, levels = reader.read_image(i), reader.read_label(i), reader.read_levels(i)
        frame_id = reader.frame_ids[i]
    h, w = label.shape
    reference = draw_quadtree_borders(enlarge(colourise(label), scale), levels, scale)
    panels = [titled(enlarge(image, scale), f"input: {frame_id}"),
              titled(reference, "reference map + quadtree leaves")]
    for k, lv in enumerate(levels):
        leaves = int(np.count_nonzero(lv.value != MIXED))
        area = 100.0 * (leaves << (2 * lv.level)) / (h * w)
        panels.append(titled(level_panel(levels, k, h, w, scale),
                             f"Q{lv.level}: {len(lv)} nodes, {leaves} leaves, {area:.1f}% decided"))
    return tile(panels, cols=FIGURE_COLS, pad=FIGURE_PAD)
