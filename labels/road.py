"""The road surface: the road's height as a smooth function of depth and lateral position.

Camera coordinates: x right, y down, z forward (metres).  The road under a point (X, Z) lies at

    Y_road(X, Z) = profile(Z) + roll * X + camber * clip(X, -camber_width, camber_width)**2

profile: a linear spline over `LabelConfig.road_knots` (depths), extended linearly beyond the first
and last knot: the longitudinal profile, i.e. grade changes (a v-disparity road profile, Labayrade et
al. 2002, written in metres).  roll: the road's tilt across, seen from the camera; camber: its crown
across (a parabola, > 0 for a crown, flat beyond +-camber_width; Saleem et al. 2017 fit such polynomial ground
manifolds).  The signed height of a point
is s = Y - Y_road(X, Z): positive below the road, negative above it (a kerb, a sidewalk, an obstacle).

The fit is deterministic: no random draw, no seed; the same depth gives the same surface whatever the
frame is called, the worker or the order of frames (`labels.road_fit.fit_road`; docs/ROAD.md has the
steps and how they were chosen).  The rig prior (a level road at camera_height) is the fallback when
the depth cannot carry a fit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from labels.calibration import Calibration
from labels.config import LabelConfig

__all__ = ["RoadSurface", "SURFACE", "PRIOR", "PLANE", "SOURCE_NAMES", "prior_surface", "surface_from_plane",
           "rays", "back_project", "height_slope", "tolerance"]

SURFACE, PRIOR, PLANE = 0, 1, 2  # ground_source: the fitted surface, the rig prior, the search's plane
SOURCE_NAMES = {SURFACE: "surface", PRIOR: "prior", PLANE: "plane"}


def rays(calib: Calibration) -> tuple[np.ndarray, np.ndarray]:
    """Normalised image coordinates: u (W,) = (col - cx) / fx and v (H,) = (row - cy) / fy, float32.

    A pixel (row, col) at depth Z is the point (Z u[col], Z v[row], Z).
    """
    u = (np.arange(calib.width, dtype=np.float32) - np.float32(calib.cx)) / np.float32(calib.fx)
    v = (np.arange(calib.height, dtype=np.float32) - np.float32(calib.cy)) / np.float32(calib.fy)
    return u, v


def back_project(depth: np.ndarray, calib: Calibration) -> np.ndarray:
    """(H, W) float32 Z in metres -> (H, W, 3) float32 camera coordinates X, Y, Z."""
    u, v = rays(calib)
    return np.stack([depth * u[None, :], depth * v[:, None], depth], axis=-1)


def height_slope(calib: Calibration, config: LabelConfig) -> float:
    """Metres of road height per metre of depth that `disparity_tolerance` px of disparity error
    causes: a road point at depth Z seen with disparity error e lies h * e * Z / (fx * B) off the
    road (relative depth error e / d = e * Z / (fx * B), times the camera height h)."""
    return config.camera_height * config.disparity_tolerance / (calib.fx * calib.baseline)


def tolerance(z: np.ndarray, slope: float, base: float) -> np.ndarray:
    """base + slope * z: the height band [m] at depth z [m] (z's dtype)."""
    t = z.dtype.type
    out = z * t(slope)
    out += t(base)
    return out


def _spline(knots: np.ndarray, values: np.ndarray, q: np.ndarray) -> np.ndarray:
    """The linear spline through (knots, values) at q, extended linearly beyond both ends (q's dtype)."""
    k, v = knots.astype(q.dtype), values.astype(q.dtype)
    out = np.interp(q, k, v).astype(q.dtype, copy=False)  # flat beyond the ends; then the end slopes
    first, last = (v[1] - v[0]) / (k[1] - k[0]), (v[-1] - v[-2]) / (k[-1] - k[-2])
    with np.errstate(invalid="ignore"):
        out += np.where(q < k[0], (q - k[0]) * first, 0) + np.where(q > k[-1], (q - k[-1]) * last, 0)
    return out


@dataclass(frozen=True)
class RoadSurface:
    """The road height Y_road(X, Z) = profile(Z) + roll X + camber clip(X, +-camber_width)^2 [m, y down].

    knots (K,) depths [m] and profile (K,) the road height under X = 0 at each (a linear spline,
    extended linearly beyond its outer knots); roll [m/m]; camber [1/m]: the road's crown across it
    (> 0, y pointing down: the edges lie lower), a parabola flat beyond +-camber_width [m].  source SURFACE, PLANE or PRIOR;
    inliers: the points that supported the fit (0 for the prior)."""

    knots: np.ndarray
    profile: np.ndarray
    roll: float
    camber: float
    camber_width: float
    source: int
    inliers: int

    def road_y(self, x: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Y_road at lateral position x and depth z (arrays of one shape, in z's dtype)."""
        t = z.dtype.type
        xc = np.clip(x.astype(z.dtype), t(-self.camber_width), t(self.camber_width))
        return _spline(self.knots, self.profile, z) + t(self.roll) * x.astype(z.dtype) + t(self.camber) * xc * xc

    def signed_height(self, z: np.ndarray, calib: Calibration) -> np.ndarray:
        """(H, W) s = Y - Y_road [m] of every pixel at depth z (H, W) [m]: > 0 below the road."""
        u, v = rays(calib)
        uu, vv = u.astype(z.dtype)[None, :], v.astype(z.dtype)[:, None]
        with np.errstate(invalid="ignore", over="ignore"):
            x = z * uu
            return z * vv - self.road_y(x, z)

    @property
    def camera_height(self) -> float:
        """Metres from the camera down to the road surface under it (Y_road at X = 0, Z = 0)."""
        return float(self.road_y(np.zeros(1), np.zeros(1))[0])

    @property
    def plane(self) -> np.ndarray:
        """(4,) float64 n_x, n_y, n_z, d (n . X + d = 0, |n| = 1, n_y > 0): the least-squares plane of
        the surface over +-camber_width and the knots' depths (the shards' `ground_plane`)."""
        x, z = np.meshgrid(np.linspace(-self.camber_width, self.camber_width, 9),
                           np.linspace(self.knots[0], self.knots[-1], 17))
        x, z = x.ravel(), z.ravel()
        y = self.road_y(x, z)
        (a0, ax, az), *_ = np.linalg.lstsq(np.stack([np.ones_like(x), x, z], 1), y, rcond=None)
        n = np.array([-ax, 1.0, -az])  # Y - ax X - az Z - a0 = 0
        norm = float(np.linalg.norm(n))
        return np.array([*(n / norm), -a0 / norm])

    def coefficients(self) -> np.ndarray:
        """(K + 2,) float64: the profile heights, then roll and camber (the shards' `ground_surface`)."""
        return np.array([*self.profile, self.roll, self.camber], dtype=np.float64)

    @property
    def tilt_deg(self) -> float:
        """Angle between the fitted plane's normal and the camera's y axis, in degrees."""
        return float(math.degrees(math.acos(min(1.0, abs(self.plane[1])))))


def surface_from_plane(config: LabelConfig, height: float, pitch: float, roll: float, source: int,
                       inliers: int) -> RoadSurface:
    """The surface Y = height + pitch * Z + roll * X: a plane written on the knots."""
    knots = np.asarray(config.road_knots, dtype=np.float64)
    return RoadSurface(knots, height + pitch * knots, float(roll), 0.0, config.camber_width, source, int(inliers))


def prior_surface(config: LabelConfig) -> RoadSurface:
    """The rig prior: a level road camera_height below the camera."""
    return surface_from_plane(config, config.camera_height, 0.0, 0.0, PRIOR, 0)
