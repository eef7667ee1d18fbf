"""Random road scenes: a ground plane, boxes (cars, pedestrians, buildings, walls) and poles.

World frame: X right, Y up, Z forward along the road, metres; the road is the plane Y = 0 (or, with
a `road.Road`, a cambered, graded surface with kerbs, Y = 0 under the camera) and the left camera
sits at (0, camera_height, 0).  Everything a view sees is a function of these world coordinates
only, so both cameras of the rig see each surface point alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from pipeline.synth.road import Road

__all__ = ["Box", "Pole", "Scene", "Material", "sample_scene", "drive_style"]


class Material:
    """Surface kinds; they pick the texture and the semantic class (GROUND -> road, else obstacle)."""

    GROUND, CAR, PEDESTRIAN, BUILDING, WALL, POLE = range(6)


@dataclass(frozen=True)
class Box:
    """Box standing on the road: centre (x, z) of its footprint, half sizes, yaw (rad, about Y)."""

    x: float
    z: float
    half: tuple[float, float, float]  # half width (local x), half height, half length (local z)
    yaw: float
    material: int
    color: tuple[float, float, float]  # RGB albedo 0..255
    tex_offset: float  # decorrelates the noise of different objects
    base: float = 0.0  # world Y of its bottom face (the lowest road point under it)


@dataclass(frozen=True)
class Pole:
    """Vertical cylinder standing on the road at (x, z)."""

    x: float
    z: float
    radius: float
    height: float
    color: tuple[float, float, float]
    tex_offset: float
    base: float = 0.0  # world Y of its foot


@dataclass(frozen=True)
class Scene:
    """One frame's world and camera attitude (radians)."""

    boxes: tuple[Box, ...]
    poles: tuple[Pole, ...]
    road_half_width: float
    lane_width: float
    sidewalk_width: float
    pitch: float
    roll: float
    yaw: float
    asphalt: tuple[float, float, float]
    road: Road | None = None  # None: the plane Y = 0 (road_half_width, sidewalk_width say where it is road)


def drive_style(rng: np.random.Generator) -> dict:
    """Per-drive look shared by its frames: road width, lanes, building palette."""
    lanes = int(rng.integers(2, 4))
    lane_width = float(rng.uniform(3.2, 3.7))
    return dict(
        road_half_width=lanes * lane_width / 2 + 0.5 + float(rng.uniform(0, 1.5)),
        lane_width=lane_width,
        sidewalk_width=float(rng.uniform(1.5, 3.5)),
        asphalt=tuple(float(v) for v in rng.uniform(70, 110) * np.array([1.0, 1.0, 1.03])),
        facade_hue=float(rng.uniform(0, 1)),
        wall_prob=float(rng.uniform(0.0, 0.4)),
    )


def sample_scene(rng: np.random.Generator, style: dict, pitch_std: float, roll_std: float, yaw_std: float,
                 road: Road | None = None) -> Scene:
    """One random scene for a drive style; angles' std in radians (clipped at 3 sigma).  With a
    `road`, its edges replace the style's road half width, cars stay on the road and every object
    stands on the surface; without one the draws (and so the bytes) are those of the flat plane."""
    def jitter(std: float) -> float:
        return float(np.clip(rng.normal(0, std), -3 * std, 3 * std)) if std > 0 else 0.0

    if road is not None:  # each side's half width is that side's road edge
        style = {**style, "road": road}
    boxes: list[Box] = []
    boxes += _buildings(rng, style, side=-1) + _buildings(rng, style, side=+1)
    boxes += _cars(rng, style)
    boxes += _pedestrians(rng, style, boxes)
    poles = _poles(rng, style)
    half_width = style["road_half_width"]
    if road is not None:
        boxes, poles = [_stand(road, b) for b in boxes], [_stand(road, p) for p in poles]
        half_width = (road.edge_left + road.edge_right) / 2
    return Scene(
        boxes=tuple(boxes), poles=tuple(poles), road_half_width=half_width,
        lane_width=style["lane_width"], sidewalk_width=style["sidewalk_width"],
        pitch=jitter(pitch_std), roll=jitter(roll_std), yaw=jitter(yaw_std), asphalt=style["asphalt"], road=road,
    )


def _half(style: dict, side: float) -> float:
    """Distance of the road's edge on `side` (-1 left, +1 right): the flat style's one half width,
    or the curved road's edge of that side."""
    return style["road"].edge(side) if "road" in style else style["road_half_width"]


def _stand(road: Road, obj: Box | Pole) -> Box | Pole:
    """`obj` moved to stand on the road: its base at the lowest surface point under its footprint
    (corners and centre), so no gap shows under it."""
    if isinstance(obj, Pole):
        hx = hz = obj.radius
        corners = np.array([[sx * hx, sz * hz] for sx in (-1, 0, 1) for sz in (-1, 0, 1)])
    else:
        hx, hz = obj.half[0], obj.half[2]
        c, s = math.cos(obj.yaw), math.sin(obj.yaw)
        local = np.array([[sx * hx, sz * hz] for sx in (-1, 0, 1) for sz in (-1, 0, 1)])
        corners = np.stack([c * local[:, 0] + s * local[:, 1], -s * local[:, 0] + c * local[:, 1]], axis=1)
    return replace(obj, base=road.min_height(obj.x + corners[:, 0], obj.z + corners[:, 1]))


def _color(rng: np.random.Generator, lo: float, hi: float) -> tuple[float, float, float]:
    return tuple(float(v) for v in rng.uniform(lo, hi, size=3))


def _buildings(rng: np.random.Generator, style: dict, side: int) -> list[Box]:
    """Facades (or low walls) along one side, from just ahead of the camera to ~130 m."""
    out, z = [], float(rng.uniform(-2, 6))
    inner = _half(style, side) + style["sidewalk_width"]
    while z < 130:
        length = float(rng.uniform(8, 28))
        if rng.uniform() < 0.2:  # a gap between buildings: the ground and what is behind show
            z += length * 0.5
            continue
        wall = rng.uniform() < style["wall_prob"]
        setback = float(rng.uniform(0, 0.5) if wall else rng.uniform(0, 4))
        depth = float(rng.uniform(0.3, 0.6) if wall else rng.uniform(6, 14))
        height = float(rng.uniform(1.0, 2.8) if wall else rng.uniform(4, 16))
        z0 = max(z, 1.0)  # nothing behind the image plane: keeps every corner in front of the camera
        x = side * (inner + setback + depth / 2)
        hue = (style["facade_hue"] + rng.uniform(-0.15, 0.15)) % 1.0
        base = np.array([0.6 + 0.4 * math.cos(2 * math.pi * (hue + k / 3)) for k in range(3)])
        color = tuple(float(v) for v in np.clip(base * rng.uniform(110, 200), 30, 235))
        out.append(Box(x, z0 + (z + length - z0) / 2, (depth / 2, height / 2, (z + length - z0) / 2), 0.0,
                       Material.WALL if wall else Material.BUILDING, color, float(rng.uniform(0, 256))))
        z += length + float(rng.uniform(0, 2))
    return out


def _cars(rng: np.random.Generator, style: dict) -> list[Box]:
    """Cars in the lanes and parked at the kerb, 4 m to ~70 m ahead, not overlapping."""
    out: list[Box] = []
    lane = style["lane_width"]
    for _ in range(int(rng.integers(3, 10))):
        for _attempt in range(10):
            parked = rng.uniform() < 0.35
            if parked:  # at the kerb of either side
                side = rng.choice([-1, 1])
                x = side * (_half(style, side) - 1.0)
            else:
                x = lane * float(rng.integers(-1, 2))
            x += float(rng.uniform(-0.3, 0.3))
            length, width, height = rng.uniform(3.8, 4.8), rng.uniform(1.6, 1.9), rng.uniform(1.35, 1.8)
            z = float(np.exp(rng.uniform(math.log(6.5), math.log(75))))  # near end from ~4 m on
            yaw = 0.0 if parked else float(rng.normal(0, 0.05))
            if "road" in style and abs(x) + width / 2 + 0.15 > _half(style, x):
                continue  # off the curved road: it would stand across the kerb
            if all(abs(b.x - x) > (b.half[0] + width / 2 + 0.3) or abs(b.z - z) > (b.half[2] + length / 2 + 0.5)
                   for b in out):
                out.append(Box(x, z, (width / 2, height / 2, length / 2), yaw, Material.CAR,
                               _color(rng, 25, 230), float(rng.uniform(0, 256))))
                break
    return out


def _pedestrians(rng: np.random.Generator, style: dict, others: list[Box]) -> list[Box]:
    """People on the sidewalks and a few crossing the road, 4 m to ~45 m ahead."""
    out = []
    for _ in range(int(rng.integers(0, 5))):
        on_road = rng.uniform() < 0.25
        side = rng.choice([-1, 1])
        x = float(rng.uniform(-3, 3)) if on_road else side * (_half(style, side) + rng.uniform(0.4, 1.5))
        z = float(rng.uniform(4.5, 45))
        if on_road and "road" in style and abs(x) + 0.5 > _half(style, x):
            continue  # would straddle the kerb
        if any(abs(b.x - x) < b.half[0] + 0.6 and abs(b.z - z) < b.half[2] + 0.6 for b in others + out):
            continue
        out.append(Box(x, z, (0.27, float(rng.uniform(0.8, 0.95)), 0.18), float(rng.uniform(-0.5, 0.5)),
                       Material.PEDESTRIAN, _color(rng, 20, 220), float(rng.uniform(0, 256))))
    return out


def _poles(rng: np.random.Generator, style: dict) -> list[Pole]:
    """Street lights and sign posts at the kerb, 5 m to ~90 m ahead."""
    out = []
    for _ in range(int(rng.integers(2, 8))):
        side = rng.choice([-1, 1])
        x = side * (_half(style, side) + float(rng.uniform(0.3, 0.8)))
        out.append(Pole(float(x), float(rng.uniform(5, 90)), float(rng.uniform(0.06, 0.14)),
                        float(rng.uniform(3, 8)), _color(rng, 90, 170), float(rng.uniform(0, 256))))
    return out
