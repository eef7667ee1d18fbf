"""Vectorised ray casting: per pixel, the nearest hit among the ground, boxes and poles.

The ground is the plane Y = 0, or a scene's curved `road.Road` (solved in closed form there): its
road is GROUND, a raised sidewalk SIDEWALK and a kerb face KERB (both obstacles in the truth).

A view is a camera centre and a rotation (camera -> world, camera axes x right, y down, z forward).
The ray of pixel (u, v) is d = R @ ((u - cx) / fx, (v - cy) / fy, 1), so the ray parameter t of a
hit is its depth Z along the optical axis.  Each object is only tested inside the image rectangle
its bounding box projects to, which keeps far, small objects nearly free.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labels.calibration import Calibration
from pipeline.synth.scene import Box, Pole, Scene

__all__ = ["View", "Hits", "make_views", "cast", "SKY", "GROUND", "SIDEWALK", "KERB", "TERRAIN"]

SKY, GROUND = -1, 0  # values of Hits.prim; object k has prim k + 1 (boxes first, then poles)
SIDEWALK, KERB = -2, -3  # a curved road's raised surface beyond a kerb, and the kerb's face
TERRAIN = (GROUND, SIDEWALK, KERB)


@dataclass(frozen=True)
class View:
    """One camera: centre (3,) and rotation (3, 3) camera -> world, float64; its intrinsics."""

    origin: np.ndarray
    rotation: np.ndarray
    calib: Calibration


@dataclass
class Hits:
    """Per pixel (H, W): depth t (float32 m, inf = sky), prim id (int16), box face (int8, axis*2 +
    (ray dir > 0)), and the world ray direction (3 arrays, float32)."""

    t: np.ndarray
    prim: np.ndarray
    face: np.ndarray
    dirs: tuple[np.ndarray, np.ndarray, np.ndarray]


def _rot(axis: int, angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    m = np.eye(3)
    m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
    return m


def make_views(scene: Scene, calib: Calibration, camera_height: float) -> tuple[View, View]:
    """Left and right cameras: left at (0, h, 0); right displaced by the baseline along the rig's x."""
    flip = np.diag([1.0, -1.0, 1.0])  # camera y points down, world Y up
    rotation = _rot(1, scene.yaw) @ _rot(0, scene.pitch) @ _rot(2, scene.roll) @ flip
    left = np.array([0.0, camera_height, 0.0])
    right = left + calib.baseline * rotation[:, 0]
    return View(left, rotation, calib), View(right, rotation, calib)


def cast(scene: Scene, view: View) -> Hits:
    """Nearest hit of every pixel's ray (see Hits)."""
    c = view.calib
    u = (np.arange(c.width, dtype=np.float32) - np.float32(c.cx)) / np.float32(c.fx)
    v = (np.arange(c.height, dtype=np.float32) - np.float32(c.cy)) / np.float32(c.fy)
    r = view.rotation.astype(np.float32)
    dirs = tuple(r[k, 0] * u[None, :] + r[k, 1] * v[:, None] + r[k, 2] for k in range(3))
    t = np.full((c.height, c.width), np.inf, dtype=np.float32)
    prim = np.full((c.height, c.width), SKY, dtype=np.int16)
    face = np.zeros((c.height, c.width), dtype=np.int8)
    with np.errstate(divide="ignore", invalid="ignore"):
        if scene.road is None:
            down = dirs[1] < -1e-7
            t_ground = np.float32(-view.origin[1]) / dirs[1]
            t[down] = t_ground[down]
            prim[down] = GROUND
        else:
            _cast_road(scene.road, view.origin, dirs, t, prim)
        for k, box in enumerate(scene.boxes):
            rect = _rect(view, _box_corners(box))
            if rect is not None:
                _cast_box(box, k + 1, view.origin, dirs, rect, t, prim, face)
        for k, pole in enumerate(scene.poles):
            corners = _box_corners(Box(pole.x, pole.z, (pole.radius, pole.height / 2, pole.radius), 0.0, 0,
                                       (0, 0, 0), 0, pole.base))
            rect = _rect(view, corners)
            if rect is not None:
                _cast_pole(pole, len(scene.boxes) + k + 1, view.origin, dirs, rect, t, prim)
    return Hits(t, prim, face, dirs)


def _cast_road(road, origin: np.ndarray, dirs, t: np.ndarray, prim: np.ndarray) -> None:
    """The curved road's hits (road.Road.intersect) into t / prim: GROUND, SIDEWALK or KERB."""
    t_road, part = road.intersect(origin, dirs)
    hit = np.isfinite(t_road)
    t[hit] = t_road[hit].astype(np.float32)
    raised = np.array([False, road.kerb_left > 0, road.kerb_right > 0, True, True])
    kind = np.where(part >= 3, KERB, np.where(raised[part], SIDEWALK, GROUND)).astype(np.int16)
    prim[hit] = kind[hit]


def _box_corners(box: Box) -> np.ndarray:
    """(8, 3) world corners of a box standing on Y = box.base."""
    hx, hy, hz = box.half
    local = np.array([[sx * hx, hy + sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    return local @ _rot(1, box.yaw).T + np.array([box.x, box.base, box.z])


def _rect(view: View, corners: np.ndarray) -> tuple[slice, slice] | None:
    """Image rows/cols slices that hold the projection of `corners`, None when it is off-image."""
    c = view.calib
    cam = (corners - view.origin) @ view.rotation  # world -> camera: R^T (P - O), row-wise
    if np.all(cam[:, 2] <= 0):
        return None
    if np.any(cam[:, 2] <= 0.05):  # straddles the image plane: test the whole image
        return slice(0, c.height), slice(0, c.width)
    us = c.fx * cam[:, 0] / cam[:, 2] + c.cx
    vs = c.fy * cam[:, 1] / cam[:, 2] + c.cy
    u0, u1 = max(0, int(math.floor(us.min())) - 1), min(c.width, int(math.ceil(us.max())) + 2)
    v0, v1 = max(0, int(math.floor(vs.min())) - 1), min(c.height, int(math.ceil(vs.max())) + 2)
    if u0 >= u1 or v0 >= v1:
        return None
    return slice(v0, v1), slice(u0, u1)


def _cast_box(box: Box, pid: int, origin: np.ndarray, dirs, rect, t, prim, face) -> None:
    """Slab test in the box's own frame, inside `rect`; writes nearer hits into t/prim/face."""
    rows, cols = rect
    cy, sy = math.cos(box.yaw), math.sin(box.yaw)
    dx, dy, dz = (d[rows, cols] for d in dirs)
    # world -> box frame (rotation about Y by -yaw), origin relative to the footprint centre
    ox, oy, oz = origin[0] - box.x, origin[1] - (box.base + box.half[1]), origin[2] - box.z
    local_o = (cy * ox - sy * oz, oy, sy * ox + cy * oz)
    local_d = (np.float32(cy) * dx - np.float32(sy) * dz, dy, np.float32(sy) * dx + np.float32(cy) * dz)
    t_near = np.full(dx.shape, -np.inf, dtype=np.float32)
    t_far = np.full(dx.shape, np.inf, dtype=np.float32)
    axis = np.zeros(dx.shape, dtype=np.int8)
    for k in range(3):
        d = local_d[k]
        inv = np.float32(1.0) / np.where(np.abs(d) < 1e-9, np.float32(1e-9), d)
        a = (np.float32(-box.half[k] - local_o[k])) * inv
        b = (np.float32(box.half[k] - local_o[k])) * inv
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        axis[lo > t_near] = k
        t_near = np.maximum(t_near, lo)
        t_far = np.minimum(t_far, hi)
    t_sub = t[rows, cols]
    hit = (t_near <= t_far) & (t_near > 1e-3) & (t_near < t_sub)
    positive = np.choose(axis, local_d) > 0
    t_sub[hit] = t_near[hit]
    prim[rows, cols][hit] = pid
    face[rows, cols][hit] = (axis * 2 + positive)[hit]


def _cast_pole(pole: Pole, pid: int, origin: np.ndarray, dirs, rect, t, prim) -> None:
    """Ray / vertical cylinder (side only: the top is above the camera or far away)."""
    rows, cols = rect
    dx, dy, dz = (d[rows, cols] for d in dirs)
    ox, oz = np.float32(origin[0] - pole.x), np.float32(origin[2] - pole.z)
    a = dx * dx + dz * dz
    b = 2 * (ox * dx + oz * dz)
    c = ox * ox + oz * oz - np.float32(pole.radius ** 2)
    disc = b * b - 4 * a * c
    root = (-b - np.sqrt(np.maximum(disc, 0))) / (2 * np.maximum(a, 1e-12))
    y = np.float32(origin[1]) + root * dy
    t_sub = t[rows, cols]
    hit = (disc > 0) & (root > 1e-3) & (y >= pole.base) & (y <= pole.base + pole.height) & (root < t_sub)
    t_sub[hit] = root[hit]
    prim[rows, cols][hit] = pid
