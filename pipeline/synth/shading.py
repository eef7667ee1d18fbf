"""Surface appearance: albedo patterns and noise anchored to world coordinates, Lambert shading.

Every colour is a function of the surface point (and its normal), never of the pixel, so the two
views agree wherever both see a point.  Patterns (lane markings, windows, joints) and noise octaves
are low-passed by the pixel's footprint on the surface (metres per pixel), which keeps distant
texture from aliasing differently in the two views.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from pipeline.synth.raycast import GROUND, KERB, SIDEWALK, SKY, TERRAIN, Hits, View
from pipeline.synth.road import Road
from pipeline.synth.scene import Box, Material, Pole, Scene

__all__ = ["shade"]

_TILE = 256
_SUN = np.array([0.35, 0.85, -0.4]) / np.linalg.norm([0.35, 0.85, -0.4])


def _noise_tile() -> np.ndarray:
    """Fixed (seed-independent) 256x256 float32 white-noise tile, zero mean, unit std."""
    tile = np.random.default_rng(20111026).standard_normal((_TILE, _TILE)).astype(np.float32)
    return (tile - tile.mean()) / tile.std()


_NOISE = _noise_tile()


def _band(coord: np.ndarray, period: float, lo: float, hi: float, fp: np.ndarray) -> np.ndarray:
    """Coverage (0..1) of the stripes [lo, hi) mod period by a pixel of footprint fp (m); fades to
    the mean duty cycle where the footprint is too coarse to resolve the stripes."""
    m = np.mod(coord, period)
    cov = np.clip(np.minimum(m - lo, hi - m) / np.maximum(fp, 1e-6) + 0.5, 0, 1)
    g = np.clip((period / np.maximum(fp, 1e-6) - 2) / 2, 0, 1)
    return g * cov + (1 - g) * (hi - lo) / period


def _mix(albedo: np.ndarray, color, weight: np.ndarray) -> np.ndarray:
    """Blend (N, 3) albedo towards `color` by weight (N,)."""
    return albedo + (np.asarray(color, dtype=np.float32) - albedo) * weight[:, None]


def shade(scene: Scene, view: View, hits: Hits) -> np.ndarray:
    """(H, W, 3) uint8 RGB of one view."""
    h, w = hits.t.shape
    n = h * w
    t, prim = hits.t.ravel(), hits.prim.ravel()
    d = np.stack([a.ravel() for a in hits.dirs], axis=1)
    pts = view.origin.astype(np.float32) + np.where(np.isfinite(t), t, 0)[:, None] * d
    albedo = np.zeros((n, 3), np.float32)
    normal = np.zeros((n, 3), np.float32)
    s = np.zeros((n, 2), np.float32)  # surface coordinates (m) for the noise
    param = np.zeros((n, 3), np.float32)  # noise base frequency (1/m), amplitude, offset
    # footprint of a pixel on a fronto-parallel surface, metres; grazing surfaces stretch it
    dnorm = np.sqrt(hits.dirs[0].ravel() ** 2 + hits.dirs[1].ravel() ** 2 + hits.dirs[2].ravel() ** 2)
    fp_front = np.where(np.isfinite(t), t, 0) * dnorm / np.float32(view.calib.fx)

    if scene.road is None:
        idx = np.flatnonzero(prim == GROUND)
        _ground(scene, pts[idx], fp_front[idx], d[idx] / dnorm[idx, None], albedo, normal, s, param, idx)
    else:
        idx = np.flatnonzero(np.isin(prim, TERRAIN))
        _curved_ground(scene, scene.road, prim[idx], pts[idx], fp_front[idx], d[idx] / dnorm[idx, None],
                       albedo, normal, s, param, idx)
    objects = np.flatnonzero(prim > 0)
    order = objects[np.argsort(prim[objects], kind="stable")]
    bounds = np.searchsorted(prim[order], np.arange(1, len(scene.boxes) + len(scene.poles) + 2))
    for k in range(len(scene.boxes) + len(scene.poles)):
        sel = order[bounds[k]:bounds[k + 1]]
        if sel.size == 0:
            continue
        if k < len(scene.boxes):
            _box(scene.boxes[k], pts[sel], hits.face.ravel()[sel], fp_front[sel], albedo, normal, s, param, sel)
        else:
            _pole(scene.poles[k - len(scene.boxes)], pts[sel], albedo, normal, s, param, sel)

    # explicit 3-term sums: much faster than matmul / sum(axis=1) over (N, 3) arrays
    nx, ny, nz = normal[:, 0], normal[:, 1], normal[:, 2]
    cos = np.abs(nx * d[:, 0] + ny * d[:, 1] + nz * d[:, 2]) / np.maximum(dnorm, 1e-9)
    # The road is foreshortened vertically in the image, and both views see each row at nearly the
    # same distance, so its vertical aliasing agrees between the views: filter it less than
    # surfaces foreshortened sideways (facades along the road), whose aliasing would not.
    cos = np.where((prim == GROUND) | (prim == SIDEWALK), np.sqrt(cos), cos)
    fp = fp_front / np.maximum(cos, 0.15)
    texture = 1 + _noise(s, param, fp, (h, w))
    sun = _SUN.astype(np.float32)
    light = 0.5 + 0.5 * np.clip(nx * sun[0] + ny * sun[1] + nz * sun[2], 0, 1)
    rgb = albedo * (light * texture)[:, None]
    sky = prim == SKY
    elevation = np.clip(-d[sky, 1] / dnorm[sky] * 4 + 0.3, 0, 1)[:, None]
    rgb[sky] = np.array([205, 220, 235], np.float32) * (1 - elevation) + np.array([95, 140, 210], np.float32) * elevation
    return np.clip(np.round(rgb), 0, 255).astype(np.uint8).reshape(h, w, 3)


def _noise(s: np.ndarray, param: np.ndarray, fp: np.ndarray, shape: tuple[int, int], octaves: int = 4) -> np.ndarray:
    """Sum of footprint-filtered octaves of the tile sampled at surface coordinates; (N,) float32.

    s, param, fp hold the N = H * W pixels of an image of `shape` (remap needs 2-D maps)."""
    total = np.zeros(len(s), np.float32)
    freq, amp, off = param[:, 0], param[:, 1], param[:, 2]
    # Wrap the base octave once; octave k is then base * 2**k, which stays small enough for remap's
    # fixed-point coordinates, and BORDER_WRAP repeats the tile (exact: 2**k is an integer).
    base_x = np.mod(s[:, 0] * freq + off, _TILE).reshape(shape)
    base_y = np.mod(s[:, 1] * freq + off * np.float32(0.7), _TILE).reshape(shape)
    cycles_per_px = freq * fp  # base-octave cycles per pixel footprint
    for k in range(octaves):
        scale = np.float32(2 ** k)
        sample = cv2.remap(_NOISE, base_x * scale + np.float32(37 * k), base_y * scale + np.float32(91 * k),
                           cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP).ravel()
        # full weight at >= 4 pixels per wavelength, none below 2 (Nyquist)
        weight = np.clip(np.float32(0.5) / np.maximum(cycles_per_px * scale, 1e-6) - 1, 0, 1)
        total += amp * np.float32(0.6 ** k) * weight * sample
    return total


def _ground(scene: Scene, p, fp_front, dhat, albedo, normal, s, param, idx) -> None:
    """Asphalt with lane markings, paved sidewalks, then earth; all in (X, Z) of the road plane."""
    x, z = p[:, 0], p[:, 2]
    grazing = np.maximum(np.abs(dhat[:, 1]), 0.02)
    fp_long = fp_front / grazing  # along the viewing direction the road is foreshortened
    half, lane = scene.road_half_width, scene.lane_width
    ax = np.abs(x)
    col = np.empty((len(p), 3), np.float32)
    road = ax < half
    col[:] = (120, 105, 85)  # earth beyond the sidewalks
    walk = (~road) & (ax < half + scene.sidewalk_width)
    xw, zw = x[walk], z[walk]
    joints = np.maximum(_band(zw, 0.6, 0, 0.03, fp_long[walk]), _band(xw, 0.6, 0, 0.03, fp_front[walk]))
    col[walk] = _mix(np.full((len(xw), 3), 165, np.float32), (110, 110, 110), joints)
    xr, zr, fr = x[road], z[road], fp_front[road]
    dashes = _band(xr - lane / 2 + 0.075, lane, 0, 0.15, fr) * _band(zr, 12.0, 0, 4.0, fp_long[road])
    dashes *= np.abs(xr) < half - 0.6
    edges = _band(np.abs(xr) - (half - 0.35) + 0.075, 1000.0, 0, 0.15, fr)
    asphalt = np.tile(np.asarray(scene.asphalt, np.float32), (len(xr), 1))
    col[road] = _mix(asphalt, (225, 225, 215), np.maximum(dashes, edges).astype(np.float32))
    albedo[idx] = col
    normal[idx] = (0, 1, 0)
    s[idx, 0], s[idx, 1] = x, z
    param[idx] = (6.0, 0.22, 0.0)


def _curved_ground(scene: Scene, road: Road, prim, p, fp_front, dhat, albedo, normal, s, param, idx) -> None:
    """A curved road's terrain: lanes, flush strips and aprons (a lighter asphalt), kerb faces of
    concrete, paved sidewalks then earth (raised); normals from the height field's slopes."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    fp_long = fp_front / np.maximum(np.abs(dhat[:, 1]), 0.02)
    lane, edge_l, edge_r = scene.lane_width, road.edge_left, road.edge_right
    lane_l, lane_r = road.lane_limits()  # a solid line runs along each
    col = np.tile(np.asarray(scene.asphalt, np.float32), (len(p), 1))
    flush = (prim == GROUND) & ((x < -lane_l) | (x > lane_r))
    col[flush] = np.minimum(col[flush] * 1.18 + 6, 255)
    lanes = (prim == GROUND) & ~flush
    dashes = _band(x - lane / 2 + 0.075, lane, 0, 0.15, fp_front) * _band(z, 12.0, 0, 4.0, fp_long)
    dashes *= (x > -lane_l + 0.6) & (x < lane_r - 0.6)
    lines = np.maximum(_band(x + lane_l + 0.075, 1000.0, 0, 0.15, fp_front),
                       _band(x - lane_r + 0.075, 1000.0, 0, 0.15, fp_front))
    paint = np.maximum(dashes, lines) * (prim == GROUND)
    col = _mix(col, (225, 225, 215), paint.astype(np.float32))
    walk = prim == SIDEWALK
    beyond = np.where(x < 0, -edge_l - x, x - edge_r)  # metres past the kerb line
    paving = walk & (beyond < scene.sidewalk_width)
    joints = np.maximum(_band(z, 0.6, 0, 0.03, fp_long), _band(x, 0.6, 0, 0.03, fp_front))
    col[paving] = _mix(np.full((int(paving.sum()), 3), 165, np.float32), (110, 110, 110), joints[paving])
    col[walk & ~paving] = (120, 105, 85)
    kerb = prim == KERB
    col[kerb] = _mix(np.full((int(kerb.sum()), 3), 190, np.float32), (120, 120, 115),
                     _band(z[kerb], 1.0, 0, 0.02, fp_front[kerb]))
    albedo[idx] = col
    # normal of Y = h(X, Z): (-dh/dX, 1, -dh/dZ), normalised; the kerb face's faces the road
    slope_z = road.profile_slope(z).astype(np.float32)
    slope_x = np.where(lanes | (flush & (x >= -edge_l) & (x <= edge_r)),
                       -2 * road.camber_k * (x - road.crown_x), 0).astype(np.float32)
    n = np.stack([-slope_x, np.ones_like(x), -slope_z], axis=1)
    n[kerb] = np.stack([np.where(x[kerb] < 0, 1.0, -1.0), np.zeros(int(kerb.sum())), np.zeros(int(kerb.sum()))], axis=1)
    normal[idx] = n / np.linalg.norm(n, axis=1, keepdims=True)
    s[idx, 0] = np.where(kerb, z, x)
    s[idx, 1] = np.where(kerb, y, z)
    param[idx] = np.where(kerb[:, None], np.float32([5.0, 0.15, 3.0]), np.float32([6.0, 0.22, 0.0]))


def _box(box: Box, p, face, fp, albedo, normal, s, param, idx) -> None:
    """Cars, people, facades and walls: patterns in the box's own frame (lx, ly = height, lz)."""
    c, sn = math.cos(box.yaw), math.sin(box.yaw)
    ox, oz = p[:, 0] - box.x, p[:, 2] - box.z
    lx, ly, lz = c * ox - sn * oz, p[:, 1] - box.base, sn * ox + c * oz
    axis = face // 2
    sign = np.where(face % 2 == 1, -1.0, 1.0).astype(np.float32)  # the normal faces the ray
    local_n = np.zeros((len(p), 3), np.float32)
    local_n[np.arange(len(p)), axis] = sign
    normal[idx] = np.stack([c * local_n[:, 0] + sn * local_n[:, 2], local_n[:, 1],
                            -sn * local_n[:, 0] + c * local_n[:, 2]], axis=1)
    along = np.where(axis == 0, lz, lx)  # horizontal coordinate on a vertical face
    s[idx, 0] = np.where(axis == 1, lx, along)
    s[idx, 1] = np.where(axis == 1, lz, ly)
    col = np.tile(np.asarray(box.color, np.float32), (len(p), 1))
    hx, hy, hz = box.half
    if box.material == Material.BUILDING:
        win = _band(along + box.tex_offset, 3.0, 0.9, 2.1, fp) * _band(ly, 3.2, 1.0, 2.4, fp) * (ly > 3.0)
        col = _mix(col, (45, 55, 70), win * (axis != 1))
        param[idx] = (2.0, 0.18, box.tex_offset)
    elif box.material == Material.WALL:
        col = _mix(col, (90, 80, 75), _band(ly, 0.25, 0, 0.03, fp))
        param[idx] = (4.0, 0.2, box.tex_offset)
    elif box.material == Material.CAR:
        length = np.where(axis == 0, hz, hx)
        glass = (ly > 1.1 * hy) & (ly < 1.85 * hy) & (np.abs(along) < length - 0.4) & (axis != 1)
        col = _mix(col, (40, 45, 55), glass.astype(np.float32))
        col = _mix(col, (25, 25, 25), (ly < 0.55 * hy).astype(np.float32))
        lights = (axis == 2) & (ly > 0.8 * hy) & (ly < 1.0 * hy) & (np.abs(lx) > hx - 0.35)
        col = _mix(col, (200, 30, 30), lights.astype(np.float32))
        param[idx] = (3.0, 0.12, box.tex_offset)
    else:  # pedestrian: trousers, shirt, head
        col = _mix(col, col[:, ::-1] * 0.55, (ly < 0.45 * 2 * hy).astype(np.float32))
        col = _mix(col, (205, 165, 135), (ly > 2 * hy - 0.25).astype(np.float32))
        param[idx] = (8.0, 0.15, box.tex_offset)
    albedo[idx] = col


def _pole(pole: Pole, p, albedo, normal, s, param, idx) -> None:
    """Metal pole: radial normal, surface coordinates (arc length, height)."""
    rx, rz = p[:, 0] - pole.x, p[:, 2] - pole.z
    r = np.maximum(np.hypot(rx, rz), 1e-6)
    normal[idx] = np.stack([rx / r, np.zeros_like(r), rz / r], axis=1)
    s[idx, 0] = np.arctan2(rz, rx) * pole.radius
    s[idx, 1] = p[:, 1] - pole.base
    albedo[idx] = pole.color
    param[idx] = (10.0, 0.15, pole.tex_offset)
