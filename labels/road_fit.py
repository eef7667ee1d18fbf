"""Fitting the road surface (`labels.road.RoadSurface`) to a depth map, deterministically.

    fit_road(depth, valid, calib, config) -> RoadSurface

The steps (the why is in `labels.road`): grid candidates; an exhaustive plane search near the rig
prior that prefers the lowest surface; the profile walked from near to far, bin by bin, by the same
score, then roll and camber, then the profile again; a robust, smoothed refit of the whole surface.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from labels.calibration import Calibration
from labels.config import LabelConfig
from labels.road import PLANE, SURFACE, RoadSurface, height_slope, prior_surface, rays, surface_from_plane, \
    tolerance

__all__ = ["fit_road", "road_candidates", "Candidates"]

# The search (`_search`): the best plane near the rig prior (`_search_plane`: pitch and roll on grids
# of PLANE_STEPS, each finer one over +-one coarser step around the best), its profile walked out from
# the car (`_profile_pass`), roll and camber under it (`_lateral_pass`), the profile walked again.
# Heights on a HEIGHT_STEP grid; roll and camber on grids of LATERAL_STEPS, the finer over +-one
# coarser step around the best.  At a coarse step a point
# counts for a cell if it lies within the band of any surface of the cell (the band widened by half a
# step times its lateral distance, or its square for camber).
HEIGHT_STEP = 0.01
PLANE_STEPS = (0.02, 0.005, 0.00125)  # pitch and roll steps of the plane search, coarse to fine
SEARCH_STRIDE = 3
LATERAL_STEPS = ((0.01, 0.002), (0.002, 0.0005))  # (roll, camber) steps, coarse then fine
LATERAL_ROLL_SPAN = 0.03  # the lateral pass moves the plane's roll by at most this (1.7 deg)
# A point "well below" a plane lies more than BELOW_BAND inlier bands under it.
BELOW_BAND = 1.0
REFITS = 8
CENTRING = 2  # symmetric rounds after the REFITS (see _refit)
# The profile walk (`_profile_pass`): a bin's offset is searched within TRACK_GRADE (a 10 % change
# of grade) times its length of the line through the bins before it; bins of fewer points keep the line.
TRACK_GRADE = 0.1
TRACK_POINTS = 20
# In the refit the band above the surface is ABOVE_SHARE of the band below: points at the top of the
# band (a sidewalk, the feet of obstacles) would otherwise pull the surface up, a little each round.
ABOVE_SHARE = 0.5


@dataclass(frozen=True)
class Candidates:
    """Back-projected candidate points (N,) float64 X, Y, Z [m], their image rows and cols, and the
    inlier band tol (N,) [m] at each."""

    x: np.ndarray
    y: np.ndarray
    z: np.ndarray
    rows: np.ndarray
    cols: np.ndarray
    tol: np.ndarray


def road_candidates(depth: np.ndarray, valid: np.ndarray, calib: Calibration, config: LabelConfig) -> Candidates:
    """The points a road may be fitted to: a fixed pixel grid (every `stride`-th row and column, the
    stride the smallest that keeps at most fit_points of the rows below the principal row), valid,
    with Z in [fit_min_depth, fit_max_depth].  A fixed grid, not a random draw: dropping a few pixels
    drops a few points and moves nothing else."""
    row0 = max(0, int(math.floor(calib.cy)) + 1)  # the road is below the principal row
    area = max(1, (depth.shape[0] - row0) * depth.shape[1])
    stride = max(1, math.ceil(math.sqrt(area / config.fit_points)))
    sub_z = depth[row0::stride, ::stride]
    keep = valid[row0::stride, ::stride] & (sub_z >= config.fit_min_depth) & (sub_z <= config.fit_max_depth)
    r, c = np.nonzero(keep)
    rows, cols = r * stride + row0, c * stride
    u, v = rays(calib)
    z = sub_z[r, c].astype(np.float64)
    tol = tolerance(z, height_slope(calib, config), config.fit_threshold)
    return Candidates(z * u[cols], z * v[rows], z, rows, cols, tol)


def _score(e: np.ndarray, tol: np.ndarray, below_weight: float) -> np.ndarray:
    """Per column of the residuals e (N, G) [m] from G candidate surfaces: points within their band
    tol (N, 1) or (N, G) less below_weight times the points more than BELOW_BAND bands below."""
    return (np.abs(e) <= tol).sum(0) - below_weight * (e > BELOW_BAND * tol).sum(0)


def _bins(config: LabelConfig) -> np.ndarray:
    """Depth bin edges of the profile walk: the fit range cut at the knots."""
    return np.unique(np.clip([config.fit_min_depth, *config.road_knots, config.fit_max_depth],
                             config.fit_min_depth, config.fit_max_depth))


def _profile_pass(p: Candidates, start: RoadSurface, config: LabelConfig, first_window: float) -> RoadSurface:
    """`start` with its profile walked out from the car, one depth bin at a time.

    Each bin's height offset from `start` is searched on a HEIGHT_STEP grid around the line through
    the bins before it: within first_window for the first bin with points, within max_tilt_deg's
    slope times the distance for the second, within TRACK_GRADE times its length for the others,
    by `_score` (the band less the points well below: nothing is seen through the road).  A bin of
    fewer than TRACK_POINTS points keeps the line.  The offsets at the bins' centres become the
    profile at the knots.
    """
    limit = math.tan(math.radians(config.max_tilt_deg))
    e = p.y - start.road_y(p.x, p.z)
    centres: list[float] = []
    offsets: list[float] = []
    edges = _bins(config)
    for lo, hi in zip(edges[:-1], edges[1:]):
        mid = 0.5 * (lo + hi)
        if len(offsets) >= 2:
            guess = offsets[-1] + (offsets[-1] - offsets[-2]) / (centres[-1] - centres[-2]) * (mid - centres[-1])
            reach = TRACK_GRADE * (hi - lo)
        elif offsets:
            guess, reach = offsets[-1], limit * (mid - centres[-1])
        else:
            guess, reach = 0.0, first_window
        sel = (p.z >= lo) & (p.z < hi) & (np.abs(p.x) <= config.camber_width)
        if sel.sum() < TRACK_POINTS:
            if offsets:  # an empty bin before the first with points adds nothing to the line
                centres.append(mid)
                offsets.append(guess)
            continue
        n = int(round(reach / HEIGHT_STEP))
        grid = guess + HEIGHT_STEP * np.arange(-n, n + 1)
        es, ts = e[sel], p.tol[sel]
        score = _score(es[:, None] - grid[None, :], ts[:, None], config.below_weight)
        best = float(grid[int(np.argmax(score))])  # argmax: the first best, deterministic
        # The score picks the surface (the road, not a sidewalk a kerb above it) but, one-sided, it
        # favours the low side of the road's own scatter; its height is the median of its band.
        band = np.abs(es - best) <= ts
        centres.append(mid)
        offsets.append(float(np.median(es[band])) if band.any() else best)
    if len(centres) < 2:
        delta = np.full(len(start.knots), offsets[0] if offsets else 0.0)
    else:
        delta = _hats(np.asarray(centres), start.knots) @ np.asarray(offsets)
    return replace(start, profile=start.profile + delta)


def _lateral_pass(p: Candidates, start: RoadSurface, config: LabelConfig) -> RoadSurface:
    """`start` with the roll and camber that score best (`_score`) under its profile: a grid of
    LATERAL_STEPS[0] within LATERAL_ROLL_SPAN of its roll and up to max_camber, then LATERAL_STEPS[1]
    around the best."""
    limit = math.tan(math.radians(config.max_tilt_deg))
    flat = replace(start, roll=0.0, camber=0.0)
    e0 = p.y - flat.road_y(p.x, p.z)
    xc2 = np.clip(p.x, -config.camber_width, config.camber_width) ** 2
    roll, camber = start.roll, start.camber
    spans = (LATERAL_ROLL_SPAN, config.max_camber)
    for level, (r_step, c_step) in enumerate(LATERAL_STEPS):
        if level:
            spans = LATERAL_STEPS[level - 1]
        rolls = _axis(roll, r_step, spans[0], limit)
        cambers = _axis(camber if level else 0.0, c_step, spans[1], config.max_camber)
        cambers = cambers[cambers >= 0]  # roads drain to their edges: a crown, never a trough (see _refit)
        rr, cc = (g.ravel() for g in np.meshgrid(rolls, cambers, indexing="ij"))
        e = e0[:, None] - rr[None, :] * p.x[:, None] - cc[None, :] * xc2[:, None]
        last = level == len(LATERAL_STEPS) - 1
        tol = p.tol[:, None] + (0 if last else 0.5 * (r_step * np.abs(p.x) + c_step * xc2)[:, None])
        best = int(np.argmax(_score(e, tol, config.below_weight)))
        roll, camber = float(rr[best]), float(cc[best])
    return replace(start, roll=roll, camber=camber)


def _axis(centre: float, step: float, span: float, limit: float) -> np.ndarray:
    """centre + k * step for |k * step| <= span, kept within +-limit."""
    n = int(round(span / step))
    values = centre + step * np.arange(-n, n + 1)
    return values[np.abs(values) <= limit + 1e-12]


def _plane_level(p: Candidates, pitches: np.ndarray, rolls: np.ndarray, heights: np.ndarray, widen: float,
                 below_weight: float) -> tuple[int, int, int]:
    """(pitch index, roll index, height index) of the plane Y = h + pitch Z + roll X of the grid that
    scores best (`_score`, band widened by widen times Z + |X|), the first best in grid order.

    Per (pitch, roll) the counts over all heights come from cumulative histograms of the residual
    e = Y - pitch Z - roll X: a point is in the band of height h when e - t <= h <= e + t.
    """
    n_h = len(heights)
    tol = p.tol + widen * (p.z + np.abs(p.x))
    pp, rr = np.meshgrid(pitches, rolls, indexing="ij")
    e = p.y[None, :] - pp.reshape(-1, 1) * p.z[None, :] - rr.reshape(-1, 1) * p.x[None, :]  # (G, N)
    h0 = heights[0]
    lo = np.clip(np.ceil((e - tol - h0) / HEIGHT_STEP), 0, n_h).astype(np.int64)
    hi = np.clip(np.floor((e + tol - h0) / HEIGHT_STEP) + 1, 0, n_h).astype(np.int64)
    below = np.clip(np.ceil((e - BELOW_BAND * tol - h0) / HEIGHT_STEP), 0, n_h).astype(np.int64)
    g = np.arange(e.shape[0])[:, None] * (n_h + 1)
    size = e.shape[0] * (n_h + 1)
    band = np.bincount((g + lo).ravel(), minlength=size) - np.bincount((g + hi).ravel(), minlength=size)
    band = np.cumsum(band.reshape(-1, n_h + 1), axis=1)[:, :n_h]
    under = np.bincount((g + below).ravel(), minlength=size).reshape(-1, n_h + 1)
    under = np.cumsum(under[:, ::-1], axis=1)[:, ::-1][:, 1:]  # points with a height index above h's
    gi, hi_ = divmod(int(np.argmax(band - below_weight * under)), n_h)
    pi, ri = divmod(gi, len(rolls))
    return pi, ri, hi_


def _search_plane(p: Candidates, coarse: Candidates, config: LabelConfig) -> RoadSurface:
    """The best plane near the rig prior (coarse to fine over PLANE_STEPS, the coarse steps on the
    `coarse` points, the finest on all of `p`; source PLANE)."""
    limit = math.tan(math.radians(config.max_tilt_deg))
    heights = config.camera_height + np.arange(-config.max_height_error, config.max_height_error + 1e-9, HEIGHT_STEP)
    pitch = roll = 0.0
    span = limit
    hi = 0
    for step in PLANE_STEPS:
        pitches, rolls = _axis(pitch, step, span, limit), _axis(roll, step, span, limit)
        widen = 0.0 if step == PLANE_STEPS[-1] else 0.5 * step
        points = p if step == PLANE_STEPS[-1] else coarse
        pi, ri, hi = _plane_level(points, pitches, rolls, heights, widen, config.below_weight)
        pitch, roll, span = float(pitches[pi]), float(rolls[ri]), step
    return surface_from_plane(config, float(heights[hi]), pitch, roll, PLANE, 0)


def _subgrid(p: Candidates, every: int) -> Candidates:
    """The candidates on every `every`-th row and column of their grid (a fixed grid again)."""
    rows, cols = np.unique(p.rows), np.unique(p.cols)
    keep = np.isin(p.rows, rows[::every]) & np.isin(p.cols, cols[::every])
    return Candidates(p.x[keep], p.y[keep], p.z[keep], p.rows[keep], p.cols[keep], p.tol[keep])


def _search(p: Candidates, config: LabelConfig) -> RoadSurface:
    """The surface of the search: the best plane, its profile walked out from the car, roll and
    camber under that profile, the profile walked again (source PLANE until the refit).  The plane's coarse levels and the lateral pass see every
    SEARCH_STRIDE-th candidate row and column, the rest all candidates."""
    search = _subgrid(p, SEARCH_STRIDE)
    search = search if len(search.z) >= config.min_inliers else p
    s = _search_plane(p, search, config)
    s = _profile_pass(p, s, config, 2 * HEIGHT_STEP)
    s = _lateral_pass(search, s, config)
    return _profile_pass(p, s, config, 2 * HEIGHT_STEP)


def _hats(knots: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(N, K): the linear spline's weights of each knot at q (N,), extended beyond both ends."""
    k = np.clip(np.searchsorted(knots, q) - 1, 0, len(knots) - 2)
    t = (q - knots[k]) / (knots[k + 1] - knots[k])
    a = np.zeros((len(q), len(knots)))
    rows = np.arange(len(q))
    a[rows, k] = 1 - t
    a[rows, k + 1] = t
    return a


def _slope_changes(knots: np.ndarray) -> np.ndarray:
    """(K - 2, K): the changes of a linear spline's slope at its inner knots [m/m]."""
    d = np.zeros((len(knots) - 2, len(knots)))
    for i in range(len(knots) - 2):
        left, right = knots[i + 1] - knots[i], knots[i + 2] - knots[i + 1]
        d[i, i], d[i, i + 1], d[i, i + 2] = 1 / left, -1 / left - 1 / right, 1 / right
    return d


def _refit(p: Candidates, start: RoadSurface, config: LabelConfig) -> RoadSurface:
    """Tukey-weighted least squares of the surface on the inliers of `start`, REFITS rounds with
    the narrow band above and CENTRING with the full band.

    Unknowns: the profile's K heights, roll and camber.  Penalty: road_smoothness times the
    profile's slope changes, squared and scaled by the points' total weight (the same meaning at
    any image size)."""
    knots = start.knots
    a = np.hstack([_hats(knots, p.z), p.x[:, None], np.clip(p.x, -config.camber_width, config.camber_width)[:, None] ** 2])
    k = len(knots)
    pen = np.zeros((k - 2, k + 2))
    pen[:, :k] = np.sqrt(config.road_smoothness) * _slope_changes(knots)
    surface = start
    for round_ in range(REFITS + CENTRING):
        r = p.y - surface.road_y(p.x, p.z)
        # The band above the road is ABOVE_SHARE of the band below, but in the CENTRING last rounds: trimmed
        # so, the fit sits low in the road's own scatter; symmetric rounds centre it, too few to climb.
        above = ABOVE_SHARE if round_ < REFITS else 1.0
        r /= np.where(r < 0, above * p.tol, p.tol)
        inl = np.abs(r) <= 1
        if inl.sum() < config.min_inliers:
            break
        w = (1 - r[inl] ** 2) ** 2
        aw = a[inl] * w[:, None]
        lhs = aw.T @ a[inl] + float(w.sum()) * (pen.T @ pen)
        lhs[np.diag_indices_from(lhs)] += 1e-9 * float(w.sum())  # defined where no point reaches a knot
        rhs = aw.T @ p.y[inl]
        coef = np.linalg.solve(lhs, rhs)
        if coef[-1] < 0:
            # A road is crowned to drain to its edges; a surface that rises to both sides is the road
            # between two kerbs.  Without this bound a trough-shaped fit climbs both sidewalks.
            coef = np.zeros(len(rhs))
            coef[:-1] = np.linalg.solve(lhs[:-1, :-1], rhs[:-1])
        surface = RoadSurface(knots, coef[:k], float(coef[k]), float(coef[k + 1]), config.camber_width, SURFACE,
                              int(inl.sum()))
    return surface


def _within_prior(s: RoadSurface, config: LabelConfig) -> bool:
    """The surface keeps to the rig prior's limits: the height under the camera within
    max_height_error of camera_height, every profile slope and the roll within max_tilt_deg, and
    |camber| within max_camber."""
    limit = math.tan(math.radians(config.max_tilt_deg))
    slopes = np.diff(s.profile) / np.diff(s.knots)
    return bool(abs(s.camera_height - config.camera_height) <= config.max_height_error
                and np.all(np.abs(slopes) <= limit) and abs(s.roll) <= limit and abs(s.camber) <= config.max_camber)


def _inliers_lie_flat(p: Candidates, inl: np.ndarray, config: LabelConfig) -> bool:
    """The searched surface's inliers `inl` (N,) bool span a road-like plane themselves: their own
    least-squares (orthogonal) plane is within max_tilt_deg of level.  Points on a wall, all at one
    depth, fit a steep surface of the search's family just as well, yet stand upright."""
    pts = np.stack([p.x[inl], p.y[inl], p.z[inl]], 1)
    diff = pts - pts.mean(axis=0)
    _, vecs = np.linalg.eigh(diff.T @ diff)  # 3x3 scatter: its least eigenvector is the normal
    return abs(vecs[1, 0]) >= math.cos(math.radians(config.max_tilt_deg))


def fit_road(depth: np.ndarray, valid: np.ndarray, calib: Calibration, config: LabelConfig) -> RoadSurface:
    """The road surface of (H, W) float32 depth Z [m] where `valid` (H, W) bool (see labels.road).

    Falls back to the rig prior when there are fewer than min_inliers candidates or inliers of the
    search, or those inliers stand upright; to the searched surface without its refit (source PLANE)
    when the refit leaves the prior's limits.
    """
    p = road_candidates(depth, valid, calib, config)
    if len(p.z) < config.min_inliers:
        return prior_surface(config)
    start = _search(p, config)
    inl = np.abs(p.y - start.road_y(p.x, p.z)) <= p.tol
    if inl.sum() < config.min_inliers or not _inliers_lie_flat(p, inl, config):
        return prior_surface(config)
    start = replace(start, inliers=int(inl.sum()))
    surface = _refit(p, start, config)
    if surface.source == SURFACE and _within_prior(surface, config):
        return surface
    return start if _within_prior(start, config) else prior_surface(config)
