"""`qseg-train predict`: run a checkpoint on image files and write pictures plus quadtree nodes.

For an image NAME.png of any size: crop it as labelling does (`labels.geometry.plan_geometry`:
bottom rows kept, centred horizontally, to multiples of 2**(L-1)), predict, and write
    OUT/NAME.png   the input crop beside the colourised map with the leaves' cell borders
    OUT/NAME.npz   q5_yx .. q0_yx (N, 2) int16 [row, col] in the level grid, q5_value .. q0_value
                   (N,) uint8 (0..3 class, 4 mixed: its children are on the next level),
                   crop (4,) int32 x0, y0, w, h in the original image, orig_size (2,) int32 W, H
Two inputs with the same stem (x.png, x.jpg) are written as x_png.* and x_jpg.*, never one over
the other.  An image that cannot be read, whose header is over the pixel budget
(`pipeline.base.image_header`: checked before decoding), whose crop is more than the model can
predict in the memory left (`train.predict_budget`, also from the header), that runs out of memory
anyway, whose output names are too long for the file system, or that is smaller than one top-level
cell is reported and skipped; the others are still predicted.
"""

from __future__ import annotations

import contextlib
import errno
import gc
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import torch

from labels.classes import MIXED
from labels.errors import FrameError
from labels.geometry import plan_geometry
from labels.quadtree import QuadtreeLevel, compile_quadtree
from pipeline.base.draw import colourise, draw_quadtree_borders, save_png, tile, titled
from pipeline.base.image_header import check_image_file
from pipeline.base.jpeg_decode import decode_jpeg
from pipeline.base.jpeg_header import JPEG_SUFFIXES
from pipeline.base.png_decode import decode_png
from pipeline.base.io_utils import atomic_path
from train.data import image_to_tensor
from train.dense_lite import DenseOutput
from train.evaluate import model_from_checkpoint, predict_maps, resolve_device
from train.predict_budget import PixelBudget, pixel_budget

__all__ = ["IMAGE_SUFFIXES", "list_images", "output_stems", "output_levels", "predict_image", "predict_paths"]

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".ppm", ".bmp")


def list_images(path: Path) -> list[Path]:
    """One image file, or the images directly inside a folder (sorted); error if there are none."""
    if path.is_file():
        return [path]
    found = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not found:
        raise FrameError(f"{path}: no image files ({', '.join(IMAGE_SUFFIXES)})")
    return found


def output_stems(paths: list[Path]) -> dict[Path, str]:
    """The output name (without suffix) of each input: its stem, or stem_ext for inputs that share a
    stem (x.png, x.jpg -> x_png, x_jpg).  Names that would still collide raise FrameError."""
    counts = Counter(p.stem for p in paths)
    stems = {p: p.stem if counts[p.stem] == 1 else f"{p.stem}_{p.suffix.lstrip('.')}" for p in paths}
    clash = sorted(s for s, n in Counter(stems.values()).items() if n > 1)
    if clash:
        raise FrameError(f"{paths[0].parent}: several images would be written as {clash[0]}.png; rename them")
    return stems


def _read_rgb(path: Path, num_levels: int, budget: PixelBudget) -> np.ndarray:
    width, height = check_image_file(path)  # the header against the pixel budget, before cv2 allocates it
    geom = plan_geometry(width, height, num_levels)
    problem = budget.problem(geom.width, geom.height)
    if problem:
        raise FrameError(f"{path}: {problem}")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise FrameError(f"{path}: cannot read ({exc.strerror or exc})") from None
    try:  # the decoders' complaints go into the error naming the file, never to stderr bare
        if path.suffix.lower() in JPEG_SUFFIXES:
            bgr = decode_jpeg(data, cv2.IMREAD_COLOR, path)
        else:
            bgr = decode_png(data, cv2.IMREAD_COLOR, path, kind="image")
    except cv2.error as exc:
        raise FrameError(f"{path}: not a readable image ({str(exc).strip().splitlines()[-1]})") from None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def output_levels(output, b: int = 0) -> list[QuadtreeLevel]:
    """The predicted quadtree of batch item b as QuadtreeLevels (value = argmax, 4 = mixed).

    A finest-level node whose argmax is "mixed" has no children to defer to, so it takes its best
    class, as `train.paint.paint` paints it.
    """
    levels = []
    last = len(output) - 1
    for k, lvl in enumerate(output):
        keep = lvl.coords[:, 0] == b
        logits = lvl.logits[keep].float()
        value = logits.argmax(1)
        if k == last:
            value = logits[:, :MIXED].argmax(1)
        yx = lvl.coords[keep][:, 1:].cpu().numpy().astype(np.int32)
        levels.append(QuadtreeLevel(int(lvl.level), yx, value.cpu().numpy().astype(np.uint8)))
    return levels


def predict_image(model: torch.nn.Module, rgb: np.ndarray, num_levels: int, device: torch.device):
    """(crop geometry, cropped RGB (h, w, 3) uint8, painted map (h, w) uint8, levels) for one image."""
    geom = plan_geometry(rgb.shape[1], rgb.shape[0], num_levels)
    crop = geom.image(rgb)
    maps, output = predict_maps(model, image_to_tensor(crop)[None].to(device))
    if isinstance(output, DenseOutput):  # dense-lite has no quadtree: the leaves of its map's quadtree
        return geom, crop, maps[0], compile_quadtree(maps[0], num_levels)
    return geom, crop, maps[0], output_levels(output)


def _write_npz(path: Path, levels: list[QuadtreeLevel], geom) -> None:
    arrays = {"crop": np.array(geom.crop, np.int32), "orig_size": np.array([geom.orig_width, geom.orig_height],
                                                                           np.int32)}
    for q in levels:
        arrays[f"q{q.level}_yx"] = q.yx.astype(np.int16)
        arrays[f"q{q.level}_value"] = q.value
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def predict_paths(checkpoint: str | Path, images: str | Path, out: str | Path, device: str = "auto",
                  max_megapixels: float | None = None) -> tuple[list[dict], list[str]]:
    """Predict every image of `images` -> ([{"image", "png", "npz"}] written, ["PATH: cause"] skipped).

    A bad image (unreadable, too small, over the memory budget: `train.predict_budget`, whose
    `max_megapixels` replaces the one derived from the memory left; out of memory anyway; output
    names too long) is skipped and named in the second list; errors that are not about one image
    (checkpoint, --out not writable) raise.
    """
    dev = resolve_device(device)
    model, ckpt = model_from_checkpoint(checkpoint, dev)
    model_cfg = ckpt.fit_config().model
    num_levels = model_cfg.num_levels
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = list_images(Path(images))
    stems = output_stems(paths)
    budget = pixel_budget(model_cfg, max_megapixels)
    written, failed = [], []
    for path in paths:
        try:
            written.append(_predict_one(model, path, out / stems[path], num_levels, dev, budget))
        except FrameError as exc:
            message = str(exc)
            failed.append(message if message.startswith(str(path)) else f"{path}: {message}")
    return written, failed


def _predict_one(model: torch.nn.Module, path: Path, stem: Path, num_levels: int, dev: torch.device,
                 budget: PixelBudget) -> dict:
    """Predict `path` into stem.png and stem.npz; FrameError naming what went wrong with this image."""
    try:
        geom, crop, label, levels = predict_image(model, _read_rgb(path, num_levels, budget), num_levels, dev)
    except (MemoryError, RuntimeError) as exc:
        if not isinstance(exc, MemoryError) and "memory" not in str(exc).lower():
            raise
        gc.collect()
        raise FrameError(f"{path}: out of memory predicting it (lower --max-megapixels to skip such "
                         "images up front)") from None
    overlay = draw_quadtree_borders(colourise(label), levels)
    picture = tile([titled(crop, path.name), titled(overlay, "prediction + quadtree leaves")], cols=2)
    png, npz = stem.with_name(stem.name + ".png"), stem.with_name(stem.name + ".npz")
    try:
        save_png(png, picture)
        _write_npz(npz, levels, geom)
    except OSError as exc:
        if exc.errno != errno.ENAMETOOLONG:
            raise
        with contextlib.suppress(OSError):  # never one output without the other
            png.unlink(missing_ok=True)
        raise FrameError(f"{path}: its output names are too long for the file system ({npz.name[:16]}..., "
                         f"{len(npz.name.encode())} bytes); rename it") from None
    return {"image": path, "png": png, "npz": npz}
