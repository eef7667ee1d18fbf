"""Small stereo pairs with exactly known disparity, made in memory for the stereonet tests."""

from __future__ import annotations

import cv2
import numpy as np

from labels.calibration import Calibration
from pipeline.base.frames import StereoFrame


def texture(h: int, w: int, rng: np.random.Generator, blur: float = 1.2) -> np.ndarray:
    """(h, w, 3) float32 in [0, 1]: blurred colour noise, rich enough for matching."""
    noise = rng.random((h, w, 3)).astype(np.float32)
    return np.clip(cv2.GaussianBlur(noise, (0, 0), blur) * 2.5 - 0.75, 0, 1)


def _sample(tex: np.ndarray, u: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Bilinear lookup of tex at (u, rows), u (h, w) float columns of the texture."""
    return cv2.remap(tex, u.astype(np.float32), rows.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_REFLECT)


def layered_scene(h: int = 64, w: int = 128, seed: int = 0, d_far: float = 4.0, d_near: float = 12.0,
                  boxes: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A road-like plane (disparity rising linearly from d_far at the top to d_near at the bottom)
    with `boxes` fronto-parallel textured boxes in front of it.

    Returns (left, right (h, w, 3) uint8, disparity of the left view (h, w) float32 px).
    Both views are rendered from per-layer textures with a z-buffer, so occlusions are exact.
    """
    rng = np.random.default_rng(seed)
    pad = int(d_near * 3) + 8
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float32)
    d_plane = d_far + (d_near - d_far) * ys / max(h - 1, 1)
    layers = [(texture(h, w + 2 * pad, rng), d_plane, np.ones((h, w), bool))]
    for _ in range(boxes):
        d = float(rng.uniform(d_near, d_near * 2))
        x0, y0 = int(rng.integers(0, w // 2)), int(rng.integers(0, h // 2))
        bw, bh = int(rng.integers(w // 6, w // 3)), int(rng.integers(h // 4, h // 2))
        box = np.zeros((h, w), bool)
        box[y0:y0 + bh, x0:x0 + bw] = True
        layers.append((texture(h, w + 2 * pad, rng), np.full((h, w), d, np.float32), box))
    views = []
    for sign in (0.0, 1.0):  # left: u = x; right: u = x + d (the point the left view sees at x + d)
        img = np.zeros((h, w, 3), np.float32)
        depth = np.full((h, w), -1.0, np.float32)
        disp = np.zeros((h, w), np.float32)
        for tex, d, mask in layers:
            # a box layer covers right-view column x iff x + d lies inside its left-view extent
            u = xs + sign * d
            cover = _sample(mask.astype(np.float32), u, ys) > 0.5 if sign else mask
            closer = cover & (d > depth)
            img[closer] = _sample(tex, u + pad, ys)[closer]
            depth[closer] = d[closer]
            disp[closer] = d[closer]
        views.append((img, disp))
    left = (views[0][0] * 255).round().astype(np.uint8)
    right = (views[1][0] * 255).round().astype(np.uint8)
    return left, right, views[0][1]


def make_frame(h: int = 64, w: int = 128, seed: int = 0, with_gt: bool = True, **kw) -> StereoFrame:
    """A StereoFrame of `layered_scene` with a KITTI-like calibration scaled to width w."""
    left, right, disp = layered_scene(h, w, seed, **kw)
    calib = Calibration(721.5377 * w / 1242, 721.5377 * w / 1242, w / 2, h / 2, 0.5327, w, h)
    return StereoFrame(f"test_{seed:06d}", "stereo2015", left, right, calib,
                       gt_disparity=disp if with_gt else None)


def small_config():
    """A tiny StereoNetConfig (~10k parameters) that keeps tests fast."""
    from stereonet.config import StereoNetConfig

    return StereoNetConfig(max_disparity=32, feature_channels=8, tower_blocks=1, cost_channels=8, cost_layers=1,
                           refine_channels=(8, 8, 8), refine_dilations=(1, 2))
