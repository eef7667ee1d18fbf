"""Road-plane fit: RANSAC over back-projected depth, constrained by the rig prior.

Camera coordinates: x right, y down, z forward (metres).  A plane is (n_x, n_y, n_z, d) with
n . X + d = 0 and |n| = 1, oriented so that n_y > 0; the camera then sits -d above the road.
The prior plane is n = (0, 1, 0), d = -camera_height (a level camera at the rig's mounting height).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from labels.calibration import Calibration
from labels.config import LabelConfig

__all__ = ["GroundFit", "FITTED", "PRIOR", "fit_ground", "prior_plane", "back_project", "rays", "frame_seed", "height_slope",
           "height_rate", "ground_band"]

FITTED, PRIOR = 0, 1


@dataclass(frozen=True)
class GroundFit:
    """plane (4,) float64 (n_x, n_y, n_z, d); source FITTED (0) or PRIOR (1); inliers: points that
    supported the fit (0 for the prior)."""

    plane: np.ndarray
    source: int
    inliers: int

    @property
    def camera_height(self) -> float:
        """Metres from the camera centre to the plane."""
        return float(-self.plane[3])

    @property
    def tilt_deg(self) -> float:
        """Angle between the plane normal and the camera's y axis, in degrees."""
        return float(math.degrees(math.acos(min(1.0, abs(self.plane[1])))))


def frame_seed(frame_id: str) -> int:
    """A seed from the frame id, so the RANSAC draw does not depend on worker or order."""
    return int.from_bytes(hashlib.sha256(frame_id.encode()).digest()[:8], "little")


def prior_plane(config: LabelConfig) -> np.ndarray:
    return np.array([0.0, 1.0, 0.0, -config.camera_height])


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
    """Metres of plane distance per metre of depth that `disparity_tolerance` px of disparity error
    causes on the road: a road point at depth Z seen with disparity error e lies h * e * Z / (fx * B)
    off the plane (relative depth error e / d = e * Z / (fx * B), times the camera height)."""
    return config.camera_height * config.disparity_tolerance / (calib.fx * calib.baseline)


def height_rate(calib: Calibration, plane: np.ndarray, dtype: type = np.float32) -> tuple[np.ndarray, np.floating]:
    """(rate (H, W), offset) in dtype: the point at depth Z on pixel (row, col)'s ray lies
    Z * rate[row, col] + offset [m] from the plane (n . X + d with X = Z (u, v, 1), positive below it)."""
    t = np.dtype(dtype).type
    u, v = rays(calib)
    nx, ny, nz, d = (t(x) for x in plane)
    return (nx * u.astype(t, copy=False))[None, :] + (ny * v.astype(t, copy=False) + nz)[:, None], d


def ground_band(z: np.ndarray, rate: np.ndarray, offset: np.floating, slope: float, config: LabelConfig,
                cap: bool = True) -> np.ndarray:
    """(H, W) bool: depth z [m] (H, W) puts the pixel on the road: finite, within ground_tolerance +
    slope * z of the plane (`height_rate`), and (cap) not beyond ground_max_depth when set.  Computed
    in z's dtype (labels.segment: float32; labels.uncertain: float64).  cap=False leaves
    ground_max_depth to the caller (labels.segment measures the road's noise on the whole band)."""
    t = z.dtype.type
    with np.errstate(invalid="ignore"):  # inf * 0 on a ray parallel to the road
        height = z * rate
        height += offset
        np.abs(height, out=height)
        tol = z * t(slope)
        tol += t(config.ground_tolerance)
        band = height <= tol
    band &= np.isfinite(z)
    if cap and config.ground_max_depth is not None:
        band &= z <= t(config.ground_max_depth)
    return band


def _threshold(z: np.ndarray, slope: float, config: LabelConfig) -> np.ndarray:
    return config.fit_threshold + slope * z


def _agrees_with_prior(n: np.ndarray, d: np.ndarray, config: LabelConfig) -> np.ndarray:
    """Boolean per plane (n (K, 3) with n_y > 0, d (K,)): within the tilt and height limits."""
    cos_limit = math.cos(math.radians(config.max_tilt_deg))
    return (n[:, 1] >= cos_limit) & (np.abs(-d - config.camera_height) <= config.max_height_error)


def _hypotheses(pts: np.ndarray, rng: np.random.Generator, count: int) -> tuple[np.ndarray, np.ndarray]:
    """Planes through `count` random point triples: normals (K, 3) with n_y >= 0 and offsets (K,)."""
    tri = pts[rng.integers(0, len(pts), size=(count, 3))]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).astype(np.float64)
    norm = np.linalg.norm(n, axis=1)
    keep = norm > 1e-9  # collinear triples define no plane
    n = n[keep] / norm[keep, None]
    n *= np.where(n[:, 1:2] < 0, -1.0, 1.0)
    return n, -np.einsum("kj,kj->k", n, tri[keep, 0])


def _refine(pts: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares (orthogonal) plane through (P, 3) points: unit normal with n_y >= 0, offset d."""
    centre = pts.mean(axis=0)
    diff = pts - centre
    _, vecs = np.linalg.eigh(diff.T @ diff)  # 3x3 scatter: its least eigenvector is the normal
    n = vecs[:, 0] * (1.0 if vecs[1, 0] >= 0 else -1.0)
    return n, float(-n @ centre)


def fit_ground(depth: np.ndarray, valid: np.ndarray, calib: Calibration, config: LabelConfig,
               seed: int = 0) -> GroundFit:
    """Fit the road plane to (H, W) float32 depth Z [m] where `valid` (H, W) bool.

    Candidates: valid pixels below the principal row with Z in [fit_min_depth, fit_max_depth]
    (a random `fit_points` of them when there are more).  RANSAC on a random `fit_sample` of those
    (seeded by `seed`), only hypotheses that agree with the rig prior, then a least-squares refit on
    the candidate inliers.  Falls back to the prior
    plane when there are too few candidates or inliers or the refit leaves the prior's limits.
    """
    prior = GroundFit(prior_plane(config), PRIOR, 0)
    row0 = max(0, int(math.floor(calib.cy)) + 1)  # the road is below the principal row
    sub = depth[row0:]
    flat = np.flatnonzero(valid[row0:] & (sub >= config.fit_min_depth) & (sub <= config.fit_max_depth))
    if len(flat) < config.min_inliers:
        return prior
    rng = np.random.default_rng(seed)
    if len(flat) > config.fit_points:  # a random subset fits the plane as well, at a fraction of the cost
        flat = np.sort(flat[rng.choice(len(flat), size=config.fit_points, replace=False)])
    r, c = np.divmod(flat, depth.shape[1])
    u, v = rays(calib)
    z = sub.ravel()[flat].astype(np.float64)
    pts = np.stack([z * u[c], z * v[r + row0], z], axis=1)  # only the candidates are back-projected
    slope = height_slope(calib, config)
    sample = pts[rng.choice(len(pts), size=min(len(pts), config.fit_sample), replace=False)]
    n, d = _hypotheses(sample, rng, config.fit_iterations)
    ok = _agrees_with_prior(n, d, config)
    if not ok.any():
        return prior
    n, d = n[ok], d[ok]
    residual = np.abs(sample.astype(np.float32) @ n.T.astype(np.float32) + d.astype(np.float32))  # (S, K)
    score = (residual <= _threshold(sample[:, 2:3], slope, config)).sum(axis=0)
    best = int(np.argmax(score))  # argmax takes the first maximum: deterministic
    normal, offset = n[best], d[best]
    for _ in range(2):  # refit on the inliers of the current plane, twice (the set settles)
        inl = np.abs(pts @ normal + offset) <= _threshold(pts[:, 2], slope, config)
        if inl.sum() < config.min_inliers:
            return prior
        normal, offset = _refine(pts[inl])
    if not _agrees_with_prior(normal[None], np.array([offset]), config)[0]:
        return prior
    return GroundFit(np.array([*normal, offset], dtype=np.float64), FITTED, int(inl.sum()))
