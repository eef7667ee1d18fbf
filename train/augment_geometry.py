"""Scale-and-crop jitter for a fixed-rig camera: zoom in a little, cut the original size back out.

A camera bolted to a car sees the road at nearly the same place in every frame, so the geometric
augmentation that suits it is small: a zoom by a factor in [1, 1 + max_scale] and a crop of the
original (H, W) at a random offset inside the zoomed frame (no padding, no rotation).  The image is
resized bilinearly, the label map by nearest neighbour (classes are never blended, ignore stays
ignore); the quadtree targets are then compiled again from the transformed label
(`labels.quadtree.compile_quadtree`), so image, label and quadtree always describe the same pixels.

    plan = draw_scale_crop(rng, height, width, max_scale=0.15)
    image, label = apply_scale_crop(image, label, plan)
"""

from __future__ import annotations

from typing import NamedTuple

import cv2
import numpy as np

from labels.quadtree import compile_quadtree

__all__ = ["ScaleCrop", "draw_scale_crop", "apply_scale_crop", "levels_from_label"]


class ScaleCrop(NamedTuple):
    """Zoomed size (zh, zw) >= the frame's (H, W), and the crop's top-left corner (y0, x0) in it."""

    zh: int
    zw: int
    y0: int
    x0: int


def draw_scale_crop(rng: np.random.Generator, height: int, width: int, max_scale: float) -> ScaleCrop:
    """A zoom factor uniform in [1, 1 + max_scale] and a uniform crop offset; two rng draws or three."""
    s = 1.0 + float(rng.uniform(0.0, max_scale))
    zh, zw = max(height, int(round(height * s))), max(width, int(round(width * s)))
    y0, x0 = rng.integers(0, zh - height + 1), rng.integers(0, zw - width + 1)
    return ScaleCrop(zh, zw, int(y0), int(x0))


def apply_scale_crop(image: np.ndarray, label: np.ndarray, plan: ScaleCrop) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 image and (H, W) uint8 label -> the same shapes, zoomed to plan and cropped."""
    h, w = label.shape
    if (plan.zh, plan.zw) == (h, w):
        return image, label
    big = cv2.resize(np.ascontiguousarray(image), (plan.zw, plan.zh), interpolation=cv2.INTER_LINEAR)
    big_label = cv2.resize(np.ascontiguousarray(label), (plan.zw, plan.zh), interpolation=cv2.INTER_NEAREST)
    ys, xs = slice(plan.y0, plan.y0 + h), slice(plan.x0, plan.x0 + w)
    return np.ascontiguousarray(big[ys, xs]), np.ascontiguousarray(big_label[ys, xs])


def levels_from_label(label: np.ndarray, num_levels: int) -> list[tuple[int, np.ndarray, np.ndarray]]:
    """The (level, yx (N, 2) int64, value (N,) int64) lists of the quadtree of `label`, coarse to fine."""
    return [(int(q.level), q.yx.astype(np.int64), q.value.astype(np.int64))
            for q in compile_quadtree(np.ascontiguousarray(label), num_levels)]
