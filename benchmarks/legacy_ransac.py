"""THE PRE-ISSUE-30 BASELINE, kept for comparison only: the RANSAC road plane `labels/ground.py` fitted
before issue 30 replaced it by the deterministic road surface (`labels.road`, `labels.road_fit`).

Nothing in the product imports this.  `benchmarks/bench_road_stability.py` fits it beside the new
surface to show how the two move from frame to frame.  The fit is the old `fit_ground` as it was at the
commit issue 30 started from (`git show 2226a2d9d4b7:labels/ground.py`), with its seed rule
`frame_seed(frame_id)` and its defaults frozen in `RansacConfig` (the label config has since gained and
may lose fields; the baseline must not move with it).

Camera coordinates: x right, y down, z forward (metres).  A plane is (n_x, n_y, n_z, d) with
n . X + d = 0, |n| = 1, n_y > 0; the camera then sits -d above the road.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass

import numpy as np

from labels.calibration import Calibration
from labels.road import rays

__all__ = ["RansacConfig", "RansacPlane", "FITTED", "PRIOR", "frame_seed", "fit_ransac_plane"]

FITTED, PRIOR = 0, 1


@dataclass(frozen=True)
class RansacConfig:
    """The old LabelConfig fields the RANSAC read, at their pre-issue-30 defaults."""

    camera_height: float = 1.65
    disparity_tolerance: float = 1.0
    fit_min_depth: float = 3.0
    fit_max_depth: float = 40.0
    fit_threshold: float = 0.05
    fit_iterations: int = 100
    fit_points: int = 20000
    fit_sample: int = 1000
    min_inliers: int = 200
    max_tilt_deg: float = 10.0
    max_height_error: float = 0.5


@dataclass(frozen=True)
class RansacPlane:
    """plane (4,) float64 (n_x, n_y, n_z, d); source FITTED (0) or PRIOR (1); inliers (0 for the prior)."""

    plane: np.ndarray
    source: int
    inliers: int

    @property
    def camera_height(self) -> float:
        """Metres from the camera centre to the plane."""
        return float(-self.plane[3])


def frame_seed(frame_id: str) -> int:
    """The old seed rule: a seed from the frame id (so the draw did not depend on worker or order)."""
    return int.from_bytes(hashlib.sha256(frame_id.encode()).digest()[:8], "little")


def _prior(config: RansacConfig) -> RansacPlane:
    return RansacPlane(np.array([0.0, 1.0, 0.0, -config.camera_height]), PRIOR, 0)


def _threshold(z: np.ndarray, slope: float, config: RansacConfig) -> np.ndarray:
    return config.fit_threshold + slope * z


def _agrees_with_prior(n: np.ndarray, d: np.ndarray, config: RansacConfig) -> np.ndarray:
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


def fit_ransac_plane(depth: np.ndarray, valid: np.ndarray, calib: Calibration, config: RansacConfig,
                     seed: int = 0) -> RansacPlane:
    """The old `fit_ground`: RANSAC (seeded by `seed`) on a random `fit_sample` of the valid pixels
    below the principal row with Z in [fit_min_depth, fit_max_depth] (a random `fit_points` of them
    when there are more), only hypotheses within the rig prior's limits, then two least-squares refits
    on the inliers; the rig prior when there are too few candidates or inliers or the refit leaves
    the limits.  The old segmenter passed only pixels with sigma <= disparity_tolerance as `valid`."""
    prior = _prior(config)
    row0 = max(0, int(math.floor(calib.cy)) + 1)  # the road is below the principal row
    sub = depth[row0:]
    flat = np.flatnonzero(valid[row0:] & (sub >= config.fit_min_depth) & (sub <= config.fit_max_depth))
    if len(flat) < config.min_inliers:
        return prior
    rng = np.random.default_rng(seed)
    if len(flat) > config.fit_points:
        flat = np.sort(flat[rng.choice(len(flat), size=config.fit_points, replace=False)])
    r, c = np.divmod(flat, depth.shape[1])
    u, v = rays(calib)
    z = sub.ravel()[flat].astype(np.float64)
    pts = np.stack([z * u[c], z * v[r + row0], z], axis=1)
    slope = config.camera_height * config.disparity_tolerance / (calib.fx * calib.baseline)
    sample = pts[rng.choice(len(pts), size=min(len(pts), config.fit_sample), replace=False)]
    n, d = _hypotheses(sample, rng, config.fit_iterations)
    ok = _agrees_with_prior(n, d, config)
    if not ok.any():
        return prior
    n, d = n[ok], d[ok]
    residual = np.abs(sample.astype(np.float32) @ n.T.astype(np.float32) + d.astype(np.float32))  # (S, K)
    score = (residual <= _threshold(sample[:, 2:3], slope, config)).sum(axis=0)
    best = int(np.argmax(score))
    normal, offset = n[best], d[best]
    for _ in range(2):  # refit on the inliers of the current plane, twice
        inl = np.abs(pts @ normal + offset) <= _threshold(pts[:, 2], slope, config)
        if inl.sum() < config.min_inliers:
            return prior
        normal, offset = _refine(pts[inl])
    if not _agrees_with_prior(normal[None], np.array([offset]), config)[0]:
        return prior
    return RansacPlane(np.array([*normal, offset], dtype=np.float64), FITTED, int(inl.sum()))
