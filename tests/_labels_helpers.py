"""Test helpers of the labels stage: made-up labelled frames for shard tests."""

from __future__ import annotations

import numpy as np

from labels.quadtree import IGNORE, compile_quadtree
from pipeline.shards.store import LabelledFrame


def make_labelled_frame(seed: int, height: int = 64, width: int = 96, num_levels: int = 6,
                        depth: bool = False) -> LabelledFrame:
    """A random but blocky frame: image noise, a label map of 4x4 blocks with some ignore pixels."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 4, size=(height // 4, width // 4)).astype(np.uint8)
    label = coarse.repeat(4, 0).repeat(4, 1)
    label[rng.random((height, width)) < 0.05] = IGNORE
    return LabelledFrame(
        frame_id=f"synthetic_{seed:06d}", drive=f"drive_{seed % 3}", split=("train", "val")[seed % 2],
        image=rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8),
        label=label, levels=compile_quadtree(label, num_levels),
        calib=np.array([700.0, 700.0, width / 2, height / 2, 0.54]),
        crop=np.array([13, 23, width, height], np.int32), orig_size=np.array([width + 26, height + 23], np.int32),
        ground_plane=np.array([0.0, 1.0, 0.0, -1.65]), ground_surface=np.array([1.65] * 6 + [0.0, 0.0]), ground_source=seed % 2,
        depth=rng.uniform(0, 80, size=(height, width)).astype(np.float32) if depth else None,
    )


# --- an analytic road scene and an in-memory manifest (no files, no renderer needed) ---------------

import hashlib  # noqa: E402

import pandas as pd  # noqa: E402

from labels.calibration import Calibration  # noqa: E402
from labels.errors import FrameError  # noqa: E402
from pipeline.base.frames import StereoFrame  # noqa: E402

FX, BASELINE, CAMERA_HEIGHT = 721.5377, 0.5327, 1.65


def road_scene(seed: int, width: int = 320, height: int = 96, pitch_deg: float = 0.0):
    """Exact depth Z (H, W) float32 (inf = sky) and a road mask (H, W) bool of a flat road 1.65 m
    below a camera pitched by pitch_deg, with random upright boxes (fronto-parallel) on it."""
    rng = np.random.default_rng(seed)
    fx = FX * width / 1242
    calib = Calibration(fx, fx, width / 2 - 0.5, height * 0.46, BASELINE, width, height)
    u = (np.arange(width) - calib.cx) / fx
    v = (np.arange(height) - calib.cy) / fx
    uu, vv = np.meshgrid(u, v)
    # Ray (u, v, 1) in camera coordinates; the road is n . X = h with n = (0, cos p, sin p).
    p = np.radians(pitch_deg)
    denom = vv * np.cos(p) + np.sin(p)
    z_road = np.where(denom > 1e-6, CAMERA_HEIGHT / np.maximum(denom, 1e-6), np.inf)
    depth, road = z_road.copy(), np.isfinite(z_road)
    for _ in range(rng.integers(2, 6)):
        z_box = rng.uniform(4, 45)
        x0 = rng.uniform(-8, 6)
        w, top = rng.uniform(0.5, 4), rng.uniform(0.5, 3.0)
        # The box stands on the road: its bottom edge at height h (pitch ignored for its extent).
        hit = (uu * z_box >= x0) & (uu * z_box <= x0 + w) & (vv * z_box <= CAMERA_HEIGHT) \
            & (vv * z_box >= CAMERA_HEIGHT - top) & (z_box < depth)
        depth[hit], road[hit] = z_box, False
    return depth.astype(np.float32), road, calib


class FakeManifest:
    """The Manifest surface a labelling run uses, over analytic scenes; `bad` rows fail to load."""

    def __init__(self, n: int, width: int = 320, height: int = 96, bad: tuple[int, ...] = (),
                 delay: float = 0.0) -> None:
        self.width, self.height, self.bad, self.delay = width, height, set(bad), delay
        ids = [f"stereo2015_training_{i:06d}" for i in range(n)]
        self.rows = pd.DataFrame({"frame_id": ids, "drive": ids, "split": [("train", "val")[i % 4 == 3] for i in range(n)],
                                  "width": width, "height": height})
        self.content_hash = hashlib.sha256(f"fake-{n}-{width}x{height}-{sorted(bad)}".encode()).hexdigest()

    def load_frame(self, i: int) -> StereoFrame:
        if self.delay:
            import time
            time.sleep(self.delay)
        if i in self.bad:
            raise FrameError(f"image_2/{i:06d}_10.png: corrupt PNG (test)")
        depth, _, calib = road_scene(i, self.width, self.height)
        rng = np.random.default_rng(i)
        image = rng.integers(0, 256, size=(self.height, self.width, 3), dtype=np.uint8)
        disparity = np.where(np.isfinite(depth), calib.fx * calib.baseline / depth, 0).astype(np.float32)
        fid = self.rows.frame_id[i]
        return StereoFrame(fid, "stereo2015", image, image.copy(), calib, disparity, drive=fid)


def curved_road_scene(width: int = 320, height: int = 96, grade: float = 0.03, grade_start: float = 12.0,
                      camber: float = 0.003, roll: float = 0.005, kerb_x: float | None = 3.5,
                      kerb_height: float = 0.12, obstacles: bool = True, seed: int = 0,
                      sidewalk_width: float = 3.0, left_wall: float = -7.0):
    """Exact depth (H, W) float32 (inf: sky), the road mask (H, W) bool and calib of a road that is not
    one plane: camera CAMERA_HEIGHT above it; it rises by `grade` (m/m) from grade_start metres on,
    tilts by `roll` and curves across by `camber` (Y += camber X^2, |X| <= 5 m; y points down, so
    camber > 0 is a crown); beyond X = kerb_x a sidewalk kerb_height above the road and
    sidewalk_width wide, then a facade (kerb_x None: road up to a facade at X = 10); a facade at
    X = left_wall on the left; a few upright boxes on the road.
    Found by marching every pixel's ray to its first point at or below the surface (2 cm steps)."""
    fx = FX * width / 1242
    calib = Calibration(fx, fx, width / 2 - 0.5, height * 0.46, BASELINE, width, height)
    u = ((np.arange(width) - calib.cx) / fx)[None, :]
    v = ((np.arange(height) - calib.cy) / fx)[:, None]

    def road_y(x, z):
        rise = grade * np.maximum(z - grade_start, 0.0) ** 2 / (2 * 10.0)  # a 10 m vertical curve, then grade
        rise = np.where(z > grade_start + 10, grade * (z - grade_start - 5.0), rise)
        xc = np.clip(x, -5, 5)
        return CAMERA_HEIGHT - rise + roll * x + camber * xc * xc

    right_wall = 10.0 if kerb_x is None else kerb_x + sidewalk_width

    def surface_y(x, z):
        y = road_y(x, z)
        if kerb_x is not None:
            y = np.where(x > kerb_x, y - kerb_height, y)
        return np.where((x > right_wall) | (x < left_wall), -1e3, y)  # a facade: every ray there stops

    depth = np.full((height, width), np.inf)
    for z in np.arange(1.0, 80.0, 0.02):
        hit = ~np.isfinite(depth) & (z * v >= surface_y(z * u, z))
        depth[hit] = z
    x = depth * u
    y = depth * v
    road = np.isfinite(depth) & (x <= (right_wall if kerb_x is None else kerb_x)) & (x >= left_wall) \
        & (np.abs(y - road_y(x, depth)) < 0.05)
    if obstacles:
        rng = np.random.default_rng(seed)
        for _ in range(3):
            z_box, x0 = rng.uniform(6, 35), rng.uniform(-6, 1)
            w, top = rng.uniform(0.8, 2.5), rng.uniform(0.8, 2.0)
            base = road_y(np.float64(x0), np.float64(z_box))
            hit = (u * z_box >= x0) & (u * z_box <= x0 + w) & (v * z_box <= base) & (v * z_box >= base - top) \
                & (z_box < depth)
            depth[hit], road[hit] = z_box, False
    return depth.astype(np.float32), road, calib
