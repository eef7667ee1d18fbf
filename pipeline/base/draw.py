"""Shared drawing with cv2: class colours, quadtree borders, level panels, bar charts, text.

Every picture qseg makes (`qseg-pipeline inspect --png`, `stats --plot`, the trainer's predictions,
the demo report) is drawn from these pieces, so that a class has one colour everywhere.

Conventions: images are `(H, W, 3) uint8` **RGB** (cv2 itself works in BGR; `save_png` converts at
the edge). Label maps are `(H, W) uint8` with 0 ground, 1 close, 2 middle, 3 far, 4 mixed,
255 ignore. A quadtree is a list of objects with `.level` (int), `.yx` `(N, 2)` [row, col] in the
level grid `(H >> level, W >> level)` and `.value` `(N,)` uint8 (as `labels.quadtree.QuadtreeLevel`).
"""

from __future__ import annotations

import os
from typing import Iterable, Sequence

import cv2
import numpy as np

from labels.classes import CLASS_NAMES, CLASSES, IGNORE, IGNORE_COLOR, MIXED, MIXED_COLOR
from pipeline.base.io_utils import atomic_path

__all__ = [
    "CLASS_NAMES", "CLASS_COLORS", "MIXED", "IGNORE", "MIXED_COLOR", "IGNORE_COLOR", "BORDER_COLOR", "PALETTE",
    "colourise", "enlarge", "leaf_id_map", "border_mask", "quadtree_border_mask", "draw_quadtree_borders",
    "level_panel", "TITLE_HEIGHT",
    "put_text", "titled", "tile", "bar_chart", "save_png", "encode_png",
]

# Class id -> RGB, read from the class table (labels.classes, where ids, names and colours are
# written once; the shards record the same colours in their `class_colors` attribute).
CLASS_COLORS: dict[int, tuple[int, int, int]] = {c.id: c.rgb for c in CLASSES}

# (256, 3) uint8 look-up table from label value to RGB; values outside the scheme are magenta so
# that a corrupt map is visible rather than silently black.
PALETTE = np.full((256, 3), (255, 0, 255), dtype=np.uint8)
for _value, _rgb in CLASS_COLORS.items():
    PALETTE[_value] = _rgb
PALETTE[MIXED] = MIXED_COLOR
PALETTE[IGNORE] = IGNORE_COLOR

BORDER_COLOR = (0, 0, 255)  # blue: not a class colour, so cell borders never read as a class
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def colourise(label: np.ndarray) -> np.ndarray:
    """Label map `(H, W)` uint8 -> `(H, W, 3)` uint8 RGB in the class colours (see `PALETTE`)."""
    if label.ndim != 2:
        raise ValueError(f"colourise wants an (H, W) label map, got shape {label.shape}")
    return PALETTE[label.astype(np.uint8, copy=False)]


def _upsample(grid: np.ndarray, factor: int) -> np.ndarray:
    """Repeat each cell of a grid into a factor x factor block of pixels."""
    return np.repeat(np.repeat(grid, factor, axis=0), factor, axis=1)


def enlarge(rgb: np.ndarray, scale: int) -> np.ndarray:
    """Nearest-neighbour enlargement by an integer factor (colours stay exact)."""
    return rgb if scale == 1 else _upsample(rgb, scale)


def leaf_id_map(levels: Sequence, height: int, width: int, leaves_only: bool = True,
                min_level: int = 0) -> np.ndarray:
    """`(H, W)` int64: the index of the quadtree cell covering each pixel, -1 where none does.

    Cells are numbered in the order of `levels` and, within a level, of its nodes. With
    `leaves_only` (the default) mixed nodes are skipped, so the result is the leaf partition.
    Levels finer than `min_level` get no ids (their area stays -1, one region). Where cells
    overlap (a corrupt tree) the later one wins.
    """
    ids = np.full((height, width), -1, dtype=np.int64)
    start = 0
    for lvl in levels:
        value = np.asarray(lvl.value)
        yx = np.asarray(lvl.yx, dtype=np.int64).reshape(-1, 2)
        keep = value != MIXED if leaves_only else np.ones(len(value), dtype=bool)
        if lvl.level >= min_level:
            grid = np.full((height >> lvl.level, width >> lvl.level), -1, dtype=np.int64)
            grid[yx[keep, 0], yx[keep, 1]] = start + np.flatnonzero(keep)
            up = _upsample(grid, 1 << lvl.level)
            ids = np.where(up >= 0, up, ids)
        start += len(value)
    return ids


def border_mask(ids: np.ndarray) -> np.ndarray:
    """`(H, W)` bool, one pixel wide: the top row and left column of every cell (where the id
    differs from the pixel above or to the left), plus the picture's outer frame.
    `ids` is any `(H, W)` partition map, e.g. `leaf_id_map`."""
    mask = np.zeros(ids.shape, dtype=bool)
    mask[:, 1:] |= ids[:, :-1] != ids[:, 1:]
    mask[1:, :] |= ids[:-1, :] != ids[1:, :]
    mask[0, :] = mask[-1, :] = True
    mask[:, 0] = mask[:, -1] = True
    return mask


def quadtree_border_mask(levels: Sequence, height: int, width: int, scale: int = 1,
                         leaves_only: bool = True, min_cell: int = 4) -> np.ndarray:
    """`(H * scale, W * scale)` bool: the cell borders of a quadtree of an H x W map drawn at
    `scale` times its size. Cells smaller than `min_cell` pixels on screen are not outlined
    (their borders would paint the whole cell); their area is outlined as one region."""
    min_level = 0
    while (1 << min_level) * scale < min_cell:
        min_level += 1
    ids = leaf_id_map(levels, height, width, leaves_only, min_level)
    return border_mask(_upsample(ids, scale) if scale > 1 else ids)


def draw_quadtree_borders(rgb: np.ndarray, levels: Sequence, scale: int = 1, color=BORDER_COLOR,
                          leaves_only: bool = True, min_cell: int = 4) -> np.ndarray:
    """Copy of `rgb` (an `(H * scale, W * scale, 3)` uint8 picture of an H x W map) with the
    borders of the quadtree's cells (leaves only by default) painted in `color`.

    Vectorised: the cells are painted as an id map and a border is where the id changes, so a
    tree of thousands of leaves costs a few array passes, not a loop over rectangles.
    """
    height, width = rgb.shape[0] // scale, rgb.shape[1] // scale
    out = rgb.copy()
    out[quadtree_border_mask(levels, height, width, scale, leaves_only, min_cell)] = color
    return out


def level_panel(levels: Sequence, index: int, height: int, width: int, scale: int = 1,
                dim: float = 0.3) -> np.ndarray:
    """`(H * scale, W * scale, 3)` uint8 RGB: what level `levels[index]` decides.

    The nodes of that level are drawn in their colours (leaves in the class colour, ignore leaves
    black, mixed nodes white: left to the finer levels) with their cell borders; the area the
    coarser levels already decided is shown in its class colours dimmed to `dim` of full brightness.
    """
    lvl = levels[index]
    coarser = (colourise(_paint(levels[:index], height, width)).astype(np.float32) * dim).astype(np.uint8)
    grid = np.full((height >> lvl.level, width >> lvl.level), 254, dtype=np.uint8)
    yx = np.asarray(lvl.yx, dtype=np.int64).reshape(-1, 2)
    grid[yx[:, 0], yx[:, 1]] = lvl.value
    here = _upsample(grid, 1 << lvl.level)
    out = enlarge(np.where((here != 254)[..., None], colourise(here), coarser), scale)
    return draw_quadtree_borders(out, [lvl], scale, leaves_only=False) if len(yx) else out


def _paint(levels: Iterable, height: int, width: int) -> np.ndarray:
    """Paint the leaves of `levels` into an `(H, W)` uint8 map; 255 (ignore) where none lies.

    Private on purpose: the decoder of record is `labels.quadtree.decode_quadtree`; this one only
    serves the panels, which must also draw partial trees.
    """
    out = np.full((height, width), IGNORE, dtype=np.uint8)
    for lvl in levels:
        value = np.asarray(lvl.value)
        yx = np.asarray(lvl.yx, dtype=np.int64).reshape(-1, 2)
        leaf = value != MIXED
        grid = np.full((height >> lvl.level, width >> lvl.level), 254, dtype=np.uint8)
        grid[yx[leaf, 0], yx[leaf, 1]] = value[leaf]
        up = _upsample(grid, 1 << lvl.level)
        out = np.where(up != 254, up, out)
    return out


def put_text(rgb: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.5,
             color=(255, 255, 255), background=(0, 0, 0)) -> np.ndarray:
    """Write `text` in place on `rgb` with its top-left corner at `org` (x, y) over a filled box,
    so that it stays readable on any background. Returns `rgb`."""
    thickness = 1
    (tw, th), base = cv2.getTextSize(text, _FONT, scale, thickness)
    x, y = org
    if background is not None:
        cv2.rectangle(rgb, (x, y), (x + tw + 4, y + th + base + 4), background, cv2.FILLED)
    cv2.putText(rgb, text, (x + 2, y + th + 2), _FONT, scale, color, thickness, cv2.LINE_AA)
    return rgb


TITLE_HEIGHT = 22  # pixels of the title strip `titled` adds above a panel


def titled(rgb: np.ndarray, title: str, background=(40, 44, 52)) -> np.ndarray:
    """`rgb` `(H, W, 3)` with a `TITLE_HEIGHT`-pixel strip above it holding `title`:
    result `(H + TITLE_HEIGHT, W, 3)` uint8."""
    strip = np.empty((TITLE_HEIGHT, rgb.shape[1], 3), dtype=np.uint8)
    strip[:] = background
    put_text(strip, title, (2, 1), scale=0.5, background=None)
    return np.concatenate([strip, rgb], axis=0)


def tile(panels: Sequence[np.ndarray], cols: int, pad: int = 8, background=(40, 44, 52)) -> np.ndarray:
    """Lay equal-sized `(h, w, 3)` panels out row by row, `cols` per row, `pad` pixels apart and
    around. Result `(rows*h + (rows+1)*pad, cols*w + (cols+1)*pad, 3)` uint8, rows = ceil(n/cols)."""
    if not panels:
        raise ValueError("tile needs at least one panel")
    h, w = panels[0].shape[:2]
    if any(p.shape[:2] != (h, w) for p in panels):
        raise ValueError(f"tile wants equal panels, got shapes {[p.shape for p in panels]}")
    rows = -(-len(panels) // cols)
    out = np.empty((rows * h + (rows + 1) * pad, cols * w + (cols + 1) * pad, 3), dtype=np.uint8)
    out[:] = background
    for k, panel in enumerate(panels):
        r, c = divmod(k, cols)
        y, x = pad + r * (h + pad), pad + c * (w + pad)
        out[y:y + h, x:x + w] = panel
    return out


def bar_chart(categories: Sequence[str], values, series: Sequence[str] | None = None,
              colors: Sequence[tuple[int, int, int]] | None = None, title: str = "",
              size: tuple[int, int] = (320, 480), value_format: str = "{:.1%}") -> np.ndarray:
    """A grouped bar chart as an `(height, width, 3)` uint8 RGB image, `size = (height, width)`.

    `values`: `(n_categories,)` or `(n_categories, n_series)` non-negative floats; bars are scaled
    to the largest value. `colors`: one RGB per series, or per category when there is one series
    (e.g. the class colours). Each bar is labelled with `value_format` of its value.
    """
    vals = np.asarray(values, dtype=np.float64)
    vals = vals[:, None] if vals.ndim == 1 else vals
    n_cat, n_ser = vals.shape
    if n_cat != len(categories):
        raise ValueError(f"bar_chart: {len(categories)} categories but values of shape {vals.shape}")
    height, width = size
    img = np.full((height, width, 3), 255, dtype=np.uint8)
    top, bottom, left = 42, 40 + (18 if series and n_ser > 1 else 0), 10  # top: title + value labels
    plot_h, group_w = height - top - bottom, (width - 2 * left) / n_cat
    bar_w = max(1, int(group_w * 0.8 / n_ser))
    vmax = float(np.nanmax(vals)) if vals.size and np.nanmax(vals) > 0 else 1.0
    put_text(img, title, (4, 4), color=(0, 0, 0), background=None)
    for i in range(n_cat):
        x0 = int(left + i * group_w + group_w * 0.1)
        for j in range(n_ser):
            v = float(vals[i, j]) if np.isfinite(vals[i, j]) else 0.0
            col = _bar_color(colors, i, j, n_ser)
            x, y = x0 + j * bar_w, top + plot_h - int(round(plot_h * v / vmax))
            cv2.rectangle(img, (x, y), (x + bar_w - 2, top + plot_h), col, cv2.FILLED)
            cv2.rectangle(img, (x, y), (x + bar_w - 2, top + plot_h), (0, 0, 0), 1)
            put_text(img, value_format.format(v), (x, y - 16), scale=0.35,
                     color=(0, 0, 0), background=None)
        put_text(img, categories[i], (x0, top + plot_h + 4), scale=0.45, color=(0, 0, 0), background=None)
    cv2.line(img, (left, top + plot_h), (width - left, top + plot_h), (0, 0, 0), 1)
    if series and n_ser > 1:
        _legend(img, series, colors, (left, height - 18))
    return img


_SERIES_COLORS = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189),
                  (140, 86, 75), (227, 119, 194), (127, 127, 127), (188, 189, 34), (23, 190, 207)]


def _bar_color(colors, i: int, j: int, n_ser: int) -> tuple[int, int, int]:
    if colors is None:
        return _SERIES_COLORS[j % len(_SERIES_COLORS)] if n_ser > 1 else _SERIES_COLORS[0]
    return tuple(int(c) for c in (colors[j] if n_ser > 1 else colors[i % len(colors)]))


def _legend(img: np.ndarray, series: Sequence[str], colors, org: tuple[int, int]) -> None:
    x, y = org
    for j, name in enumerate(series):
        col = _bar_color(colors, 0, j, len(series))
        cv2.rectangle(img, (x, y + 2), (x + 10, y + 12), col, cv2.FILLED)
        put_text(img, str(name), (x + 12, y - 2), scale=0.35, color=(0, 0, 0), background=None)
        x += 24 + cv2.getTextSize(str(name), _FONT, 0.35, 1)[0][0]


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an `(H, W, 3)` uint8 RGB image (or `(H, W)` gray)."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR) if rgb.ndim == 3 else rgb
    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise ValueError(f"cv2 could not encode an image of shape {rgb.shape} as PNG")
    return buf.tobytes()


def save_png(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write `rgb` `(H, W, 3)` uint8 RGB as a PNG at `path`, atomically (temp name, then rename)."""
    data = encode_png(rgb)
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
