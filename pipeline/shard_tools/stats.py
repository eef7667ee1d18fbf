"""Class and quadtree-level distributions of shards, from their small per-frame datasets only.

`qseg-pipeline stats` answers: how much of the data is road, close, middle, far obstacle; how much
has no valid depth; how much of each image each quadtree level decides (the paper's Table III:
Q5 decides over 40 %); how many nodes and leaves a frame has; how much the quadtree compresses.

It never reads images, dense maps or nodes: each shard stores per frame `class_count (N, 5)`,
`level_nodes (N, L)`, `level_leaves (N, L)` and `level_leaf_area (N, L)` (see docs/CONTRACTS.md
section 6), so tens of thousands of frames cost a few small reads per shard.

Two layers: `frames_table` turns those arrays into one pandas row per frame (the *frame table*),
`summarize` aggregates a frame table, overall or by split / drive / shard, into the *summary*, one
row per group. Both are pure; `load_frames` is the I/O edge that reads shards.

Definitions (pixel counts are pooled over the frames of a group, so big frames weigh more):
- class fraction of class c = pixels of c / valid pixels (classes 0..3);
- ignore fraction = ignore pixels / all pixels;
- level area fraction of Qk = pixels whose leaf is at level k / all pixels (sums to 1 over levels);
- nodes / leaves of Qk = mean per frame;
- pixels per leaf = all pixels / all leaves (of every level).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import pandas as pd

from labels.quadtree import CLASS_NAMES
from pipeline.base.draw import CLASS_COLORS, bar_chart, tile
from pipeline.base.errors import PipelineError
from pipeline.shards.store import ShardError, ShardReader

__all__ = [
    "StatsError", "BY_CHOICES", "COUNT_COLUMNS", "level_names", "summarize", "summary_to_json",
    "format_summary", "summary_to_csv", "plot_summary", "PLOT_PANEL", "LoadResult", "load_frames",
    "shard_files",
]

BY_CHOICES = ("split", "drive", "shard")
COUNT_COLUMNS = [f"count_{name}" for name in CLASS_NAMES] + ["count_ignore"]


class StatsError(PipelineError, ValueError):
    """Bad input to stats (no usable shard, inconsistent level counts); the message says which."""


def level_names(num_levels: int) -> list[str]:
    """Level names coarse to fine, as the shards' level columns are ordered: ['Q5', ..., 'Q0']."""
    return [f"Q{k}" for k in range(num_levels - 1, -1, -1)]


def _levels_of(table: pd.DataFrame) -> list[str]:
    """Level names ['Q5', ..., 'Q0'] of a frame table, from its `leaf_area_q<k>` columns."""
    ks = sorted((int(c[len("leaf_area_q"):]) for c in table.columns if c.startswith("leaf_area_q")), reverse=True)
    if not ks:
        raise StatsError("frame table has no leaf_area_q<k> columns")
    return [f"Q{k}" for k in ks]


def summarize(table: pd.DataFrame, by: str | None = None) -> pd.DataFrame:
    """Aggregate a frame table into one row per group.

    table: one row per frame with `count_ground .. count_far, count_ignore` (pixels) and, per
    level k, `nodes_q<k>`, `leaves_q<k>`, `leaf_area_q<k>` (as `ShardReader.frame_table()`).
    by: None (one row named 'all'), or a key column ('split', 'drive', 'shard').
    Columns of the result: `frames`; the class fractions `ground close middle far` (of valid
    pixels); `ignore` (of all pixels); `area_Qk` (fraction of all pixels, sums to 1); `nodes_Qk`,
    `leaves_Qk` (mean per frame); `pixels_per_leaf`. A group with no valid pixel has NaN classes.
    """
    if table.empty:
        raise StatsError("no frames to summarize: the shards read hold none")
    levels = _levels_of(table)
    level_cols = {f"{out}_{lv}": f"{src}_q{lv[1:]}" for out, src in
                  (("nodes", "nodes"), ("leaves", "leaves"), ("area", "leaf_area")) for lv in levels}
    missing = [c for c in (*COUNT_COLUMNS, *level_cols.values()) if c not in table.columns]
    if missing:
        raise StatsError(f"frame table lacks the columns {missing}")
    sums = table[[*COUNT_COLUMNS, *level_cols.values()]].rename(columns={v: k for k, v in level_cols.items()})
    if by is None:
        totals = sums.sum().to_frame("all").T
        totals.insert(0, "frames", len(table))
    else:
        if by not in table.columns:
            raise StatsError(f"cannot group by {by!r}: the frame table has no such column")
        grouped = sums.groupby(table[by], sort=True)
        totals = grouped.sum()
        totals.insert(0, "frames", grouped.size())
    totals = totals.astype(np.float64)  # int64 sums of ~1e10 pixels are exact in float64
    valid = totals[COUNT_COLUMNS[:4]].sum(axis=1)
    pixels = valid + totals["count_ignore"]
    valid, pixels = valid.where(valid > 0), pixels.where(pixels > 0)  # 0 -> NaN, not a division error
    out = pd.DataFrame({"frames": totals["frames"].astype(np.int64)}, index=totals.index)
    for name in CLASS_NAMES:
        out[name] = totals[f"count_{name}"] / valid
    out["ignore"] = totals["count_ignore"] / pixels
    for prefix in ("area", "nodes", "leaves"):
        for lv in levels:
            scale = pixels if prefix == "area" else totals["frames"]
            out[f"{prefix}_{lv}"] = totals[f"{prefix}_{lv}"] / scale
    leaves = totals[[f"leaves_{lv}" for lv in levels]].sum(axis=1)
    out["pixels_per_leaf"] = pixels / leaves.where(leaves > 0)
    if "confidence" in table.columns:  # the depth's frame confidence (NaN: not recorded)
        conf = table["confidence"].astype(np.float64)
        keys = pd.Series("all", index=table.index) if by is None else table[by]
        stats = conf.groupby(keys, sort=True).agg(["count", "mean", "min"])
        out["confidence_frames"] = stats["count"].reindex(out.index).fillna(0).astype(np.int64).to_numpy()
        out["confidence_mean"] = stats["mean"].reindex(out.index).to_numpy()
        out["confidence_min"] = stats["min"].reindex(out.index).to_numpy()
    out.index.name = by or "group"
    return out


def _row_to_json(row: pd.Series, levels: list[str]) -> dict:
    def num(x):
        return None if pd.isna(x) else float(x)
    return {
        "frames": int(row["frames"]),
        "class_fraction": {name: num(row[name]) for name in CLASS_NAMES},
        "ignore_fraction": num(row["ignore"]),
        "level_area_fraction": {lv: num(row[f"area_{lv}"]) for lv in levels},
        "level_nodes": {lv: num(row[f"nodes_{lv}"]) for lv in levels},
        "level_leaves": {lv: num(row[f"leaves_{lv}"]) for lv in levels},
        "pixels_per_leaf": num(row["pixels_per_leaf"]),
        "depth_confidence": {"frames": int(row.get("confidence_frames", 0)), "mean": num(row.get("confidence_mean")),
                             "min": num(row.get("confidence_min"))},
    }


def summary_to_json(overall: pd.DataFrame, grouped: pd.DataFrame | None = None) -> dict:
    """The `--json` document: the overall numbers at the top level (keys `frames`,
    `class_fraction`, `ignore_fraction`, `level_area_fraction`, `level_nodes`, `level_leaves`,
    `pixels_per_leaf`, `depth_confidence` {frames, mean, min}: the depth's frame confidence over the
    frames that record one) and, with a breakdown, `by` (its column) and `groups` {name: same keys}."""
    levels = [c[len("area_"):] for c in overall.columns if c.startswith("area_")]
    doc = _row_to_json(overall.iloc[0], levels)
    if grouped is not None:
        doc["by"] = grouped.index.name
        doc["groups"] = {str(k): _row_to_json(r, levels) for k, r in grouped.iterrows()}
    return doc


def format_summary(overall: pd.DataFrame, grouped: pd.DataFrame | None = None) -> str:
    """The readable table: class and level distributions in percent, per-frame node counts."""
    levels = [c[len("area_"):] for c in overall.columns if c.startswith("area_")]
    table = overall if grouped is None else pd.concat([grouped, overall])
    groups = table.index.astype(str).rename(None)  # no index-name header line in the printout
    pct = pd.DataFrame(index=groups)
    pct["frames"] = table["frames"].to_numpy()
    for name in CLASS_NAMES:
        pct[f"{name} %"] = 100 * table[name].to_numpy()
    pct["ignore %"] = 100 * table["ignore"].to_numpy()
    classes = pct.to_string(float_format=lambda x: f"{x:.2f}")
    lv = pd.DataFrame(index=pct.index)
    for name in levels:
        lv[f"{name} area %"] = 100 * table[f"area_{name}"].to_numpy()
    lv["px/leaf"] = table["pixels_per_leaf"].to_numpy()
    areas = lv.to_string(float_format=lambda x: f"{x:.2f}")
    nodes = pd.DataFrame(index=pct.index)
    for name in levels:
        nodes[f"{name} nodes"] = table[f"nodes_{name}"].to_numpy()
        nodes[f"{name} leaves"] = table[f"leaves_{name}"].to_numpy()
    counts = nodes.to_string(float_format=lambda x: f"{x:.1f}")
    blocks = [
        "class distribution (classes: % of valid pixels; ignore: % of all pixels)", classes, "",
        "quadtree levels: % of image area decided (leaves) at each level", areas, "",
        "nodes and leaves per frame", counts,
    ]
    if "confidence_frames" in table.columns and table["confidence_frames"].sum() > 0:
        conf = pd.DataFrame(index=pct.index)
        conf["frames"] = table["confidence_frames"].to_numpy()
        conf["mean"] = table["confidence_mean"].to_numpy()
        conf["min"] = table["confidence_min"].to_numpy()
        blocks += ["", "depth confidence without GT (0..1, per frame; stereonet.confidence)",
                   conf.to_string(float_format=lambda x: f"{x:.3f}")]
    return "\n".join(blocks)


@dataclass
class LoadResult:
    """What `load_frames` read: the frame table, the shards used and those skipped with why."""

    table: pd.DataFrame
    used: list[Path] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)


def shard_files(path: str | os.PathLike) -> list[Path]:
    """The shard files an input names: the file itself, or a directory's `*.h5` files (sorted;
    temporary files of an unfinished run, which start with a dot, are left out)."""
    path = Path(path)
    if path.is_dir():
        return sorted(p for p in path.glob("*.h5") if not p.name.startswith("."))
    return [path]


def load_frames(inputs: Sequence[str | os.PathLike]) -> LoadResult:
    """Read the frame tables of every shard the inputs name (files or directories of shards).

    Adds a `shard` column (the file's path as given). An input that is missing, an empty directory,
    a file that is not a complete shard of a known schema, or a shard whose level count differs
    from the first one read is skipped and recorded in `skipped` as (path, reason); nothing raises.
    With no usable shard, `table` is empty and `used` too.
    """
    result = LoadResult(table=pd.DataFrame())
    tables, seen, num_levels = [], set(), None
    for inp in inputs:
        path = Path(inp)
        if not path.exists():
            result.skipped.append((str(path), "no such file or directory"))
            continue
        files = shard_files(path)
        if not files:
            result.skipped.append((str(path), "directory holds no shard files (*.h5)"))
        for file in files:
            if file.resolve() in seen:
                continue
            seen.add(file.resolve())
            try:
                with ShardReader(file) as reader:
                    table, levels = reader.frame_table(), reader.num_levels
            except (ShardError, OSError, KeyError) as err:
                # ShardError names the file itself; a KeyError is a missing dataset
                reason = str(err).removeprefix(f"{file}: ")
                result.skipped.append((str(file), reason if isinstance(err, ShardError) else f"unreadable: {err}"))
                continue
            if num_levels is not None and levels != num_levels:
                result.skipped.append((str(file), f"{levels} quadtree levels, the first shard has {num_levels}"))
                continue
            num_levels = levels
            table.insert(0, "shard", str(file))
            tables.append(table)
            result.used.append(file)
    if tables:
        result.table = pd.concat(tables, ignore_index=True)
    return result


def summary_to_csv(overall: pd.DataFrame, grouped: pd.DataFrame | None = None) -> str:
    """CSV text: one row per group (and a last row `all`), the summary's columns."""
    table = overall if grouped is None else pd.concat([grouped, overall])
    table = table.copy()
    table.index = table.index.astype(str)
    table.index.name = "group"
    return table.to_csv(float_format="%.10g")


PLOT_PANEL = (360, 560)  # (height, width) pixels of each of the two bar charts of `plot_summary`


def plot_summary(overall: pd.DataFrame, grouped: pd.DataFrame | None = None) -> np.ndarray:
    """Bar charts of the class distribution (left) and the level area distribution (right),
    one bar series per group when there is a breakdown (at most 8 groups drawn).

    Returns `(360 + 16, 2 * 560 + 24, 3)` uint8 RGB: two `PLOT_PANEL` charts, 8 px apart and around.
    """
    levels = [c[len("area_"):] for c in overall.columns if c.startswith("area_")]
    table = overall if grouped is None or len(grouped) > 8 else grouped
    names = [str(k) for k in table.index]
    classes = table[[*CLASS_NAMES, "ignore"]].to_numpy(np.float64).T  # (5, groups)
    areas = table[[f"area_{lv}" for lv in levels]].to_numpy(np.float64).T  # (L, groups)
    one = classes.shape[1] == 1
    class_colors = [CLASS_COLORS[c] for c in range(4)] + [(60, 60, 60)]
    left = bar_chart([*CLASS_NAMES, "ignore"], classes[:, 0] if one else classes, series=names,
                     colors=class_colors if one else None, size=PLOT_PANEL,
                     title="classes: fraction of valid pixels (ignore: of all)")
    right = bar_chart(levels, areas[:, 0] if one else areas, series=names, size=PLOT_PANEL,
                      title="fraction of image area decided at each level")
    return tile([left, right], cols=2, pad=8)
