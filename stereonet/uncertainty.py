"""Per-pixel disparity uncertainty of the network, from its own left-right consistency.

The fused backend (`--depth fused`) keeps SGBM where SGBM's left-right check trusts it and takes the
network elsewhere.  The network's error there is not uniform: where it also disagrees with itself
(its left view's disparity against its right view's at the matched pixel) it is far more often
wrong.  This module turns that self-disagreement into a 1-sigma error bound, in pixels, that the
labels stage uses to leave pixels whose class the depth cannot decide as ignore
(`labels.uncertain`).  The model is linear,

    sigma(x) = sigma_base + sigma_per_lr * |d_L(x) - d_R(x - d_L(x))|,

and its two numbers are fitted without any ground truth, on every frame anew: SGBM's left-right
trusted matches of that frame stand in for the truth, and the fit is the chosen quantile (68 %: one
sigma of a normal) of |d_net - d_sgbm| per band of self-disagreement (`fit_sigma_model`).  Fitting
per frame follows the network into a domain it was not trained on: with the numbers fitted once on
the odometry pairs it trained on, only 55 % of KITTI 2015 000005's trusted pixels were within one
sigma (net against SGBM, no GT needed), against 68 % on those pairs.  The fused backend takes the
network only in SGBM's holes, where it errs more than on the trusted pixels the fit sees, so its sigma
there is scaled by `hole_factor`, measured without GT as well (`benchmarks/calibrate_uncertainty.py`).

Near a depth edge the left-right test says little: stereo networks smear a foreground's disparity a
few pixels over the background beside it (foreground fattening), consistently in both views.  So a
pixel close to an edge of the disparity map may belong to either side, and its sigma is at least the
spread of disparity within `edge_radius` px of it (`edge_spread`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from stereonet.errors import BackendError
from stereonet.sgbm import right_at_match

__all__ = ["UncertaintyConfig", "lr_inconsistency", "disparity_sigma", "fit_sigma_model", "frame_sigma_model",
           "disparity_edges", "edge_spread", "MAX_EDGE_RADIUS", "MAX_BANDS"]

# Bounds of the size-like fields: edge_spread's window is (2r+1)^2 px (r = 100000 asked cv2 for a
# 37 GiB kernel), and a band needs 10 trusted pixels at least.
MAX_EDGE_RADIUS = 64
MAX_BANDS = 1000


@dataclass(frozen=True)
class UncertaintyConfig:
    """How the fused backend bounds the error of its disparity, per pixel (px, one sigma).

    enabled: False gives no uncertainty (labels exactly as without it; the fused backend still makes its
        second, mirrored network pass: its hole rule reads the network's left-right consistency).
    quantile: the share of a frame's SGBM-trusted pixels whose |d_net - d_sgbm| the fitted sigma
        covers (0.68: one standard deviation of a normal error).
    bands: the number of equally populated bands of left-right inconsistency the fit uses.
    min_trusted: a frame with fewer SGBM-trusted pixels than this (10 per band at least) uses the
        fixed model below instead of its own fit.
    sigma_base, sigma_per_lr: that fixed model, sigma = sigma_base + sigma_per_lr * the network's
        left-right inconsistency [px]: the same fit pooled over the 20 unlabelled odometry pairs of
        ../shared/realdata with the `make stereonet-real` checkpoint (0.905, 0.781).
    sgbm_sigma: the sigma given to SGBM's left-right trusted pixels: 0 means "no worse than the
        labels stage assumes of stereo" (its disparity_tolerance, 1 px), so those pixels are
        labelled exactly as an SGBM run labels them.
    hole_factor: the fused backend uses the network only in SGBM's holes, where it errs more than
        on the trusted pixels the model is fitted on; its sigma there is multiplied by this.
        Default 1.78: measured without GT by `benchmarks/calibrate_uncertainty.py` on the 20 odometry
        pairs, against a second SGBM that matches some of those holes (per pair 1.47 to 2.12; that
        matcher's own errors make it err on the high side, see there).
    disagreement: where SGBM found a match but its left-right check rejected it, two estimates
        disagree, and one of them is off by at least half the gap: sigma is at least this times
        |d_net - d_sgbm| (0: not used).
    edge_radius: in SGBM's holes, a pixel within this many px (a square window) of an edge of the
        fused disparity gets a sigma of at least the disparity spread of that window (`edge_spread`;
        0: not used).  Default 8, measured without GT by `benchmarks/calibrate_uncertainty.py` on the
        20 odometry pairs: on SGBM's trusted pixels the network is off by more than 3 px on 54.5 % of
        the edge pixels themselves and 16.6 % of those 2 px away, and the share falls with the
        distance until, at 8 px (9.4 %), it is within one point of its 8.6 % plateau (10 to 20 px).
    edge_jump: a pixel is on an edge where the disparity in its 3 x 3 neighbourhood spans more than
        this [px]; the road's own gradient (about 0.3 px per row on KITTI) stays below it.
    Pixels neither method answered (the left border, filled from a row neighbour) get an infinite
    sigma: the fill is a guess, not a measurement.
    """

    enabled: bool = True
    quantile: float = 0.68
    bands: int = 20
    min_trusted: int = 2000
    sigma_base: float = 0.90
    sigma_per_lr: float = 0.78
    sgbm_sigma: float = 0.0
    hole_factor: float = 1.78
    disagreement: float = 0.5
    edge_radius: int = 8
    edge_jump: float = 2.0

    def __post_init__(self) -> None:
        for name in ("sigma_base", "sigma_per_lr", "sgbm_sigma", "hole_factor", "disagreement"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise BackendError(f"uncertainty {name} must be a finite number >= 0, got {value}")
        if isinstance(self.edge_radius, bool) or not isinstance(self.edge_radius, int) \
                or not 0 <= self.edge_radius <= MAX_EDGE_RADIUS:
            raise BackendError(f"uncertainty edge_radius must be an integer within 0..{MAX_EDGE_RADIUS} px, "
                               f"got {self.edge_radius!r}")
        if not (math.isfinite(self.edge_jump) and self.edge_jump > 0):
            raise BackendError(f"uncertainty edge_jump must be a finite number > 0, got {self.edge_jump}")
        if not 0 < self.quantile < 1:
            raise BackendError(f"uncertainty quantile must be in (0, 1), got {self.quantile}")
        if not 2 <= self.bands <= MAX_BANDS:
            raise BackendError(f"uncertainty bands must be within 2..{MAX_BANDS}, got {self.bands}")
        if self.min_trusted < 10 * self.bands:
            raise BackendError(f"uncertainty needs bands >= 2 and min_trusted >= 10 * bands, got "
                               f"{self.bands}, {self.min_trusted}")

    def to_dict(self) -> dict:
        return asdict(self)


def lr_inconsistency(disp_left: np.ndarray, disp_right: np.ndarray) -> np.ndarray:
    """(H, W) float32 |d_L(x) - d_R(round(x - d_L(x)))| px; inf where the match falls off the image.

    disp_left / disp_right: (H, W) float px, the left view's and the right view's disparity.
    """
    if disp_left.shape != disp_right.shape or disp_left.ndim != 2:
        raise BackendError(f"left/right disparities must be two (H, W) maps, got {disp_left.shape}, {disp_right.shape}")
    matched, inside = right_at_match(disp_left, disp_right)
    return np.where(inside, np.abs(disp_left - matched), np.inf).astype(np.float32)


def disparity_sigma(lr: np.ndarray, model: tuple[float, float]) -> np.ndarray:
    """(H, W) float32 sigma [px] = base + per_lr * lr for model (base, per_lr); inf stays inf."""
    base, per_lr = model
    return (np.float32(base) + np.float32(per_lr) * lr.astype(np.float32)).astype(np.float32)


def frame_sigma_model(net: np.ndarray, sgbm: np.ndarray, trusted: np.ndarray, lr: np.ndarray,
                      cfg: UncertaintyConfig) -> tuple[float, float]:
    """(base, per_lr) for one frame: `fit_sigma_model` of |net - sgbm| against lr on the trusted
    pixels with a finite lr, or (sigma_base, sigma_per_lr) when fewer than min_trusted remain.

    net, sgbm, lr: (H, W) float px; trusted: (H, W) bool, SGBM's left-right consistent pixels.
    """
    use = trusted & np.isfinite(lr)
    if use.sum() < cfg.min_trusted:
        return cfg.sigma_base, cfg.sigma_per_lr
    return fit_sigma_model(net[use] - sgbm[use], lr[use], cfg.quantile, cfg.bands)


def fit_sigma_model(error: np.ndarray, lr: np.ndarray, quantile: float = 0.68,
                    bands: int = 20) -> tuple[float, float]:
    """(sigma_base, sigma_per_lr) from samples of |error| [px] and left-right inconsistency [px].

    The samples are cut into `bands` equally populated bands of lr; in each band the `quantile` of
    the error is taken, and a line through those points (weighted by band size, clipped to >= 0) is
    the model.  Finite samples only; raises BackendError with fewer than 10 per band.
    """
    keep = np.isfinite(error) & np.isfinite(lr)
    error, lr = np.abs(error[keep]).astype(np.float64), lr[keep].astype(np.float64)
    if len(error) < 10 * bands:
        raise BackendError(f"fit_sigma_model needs at least {10 * bands} finite samples, got {len(error)}")
    if not 0 < quantile < 1:
        raise BackendError(f"quantile must be in (0, 1), got {quantile}")
    order = np.argsort(lr, kind="stable")
    parts = np.array_split(order, bands)
    x = np.array([np.median(lr[p]) for p in parts])
    y = np.array([np.quantile(error[p], quantile) for p in parts])
    weight = np.array([len(p) for p in parts], dtype=np.float64)
    slope, base = np.polyfit(x, y, 1, w=np.sqrt(weight))
    return max(0.0, float(base)), max(0.0, float(slope))


def _finite(disparity: np.ndarray) -> np.ndarray:
    """float32 copy with non-finite disparities as 0."""
    return np.where(np.isfinite(disparity), disparity, 0).astype(np.float32)


def _spread(d: np.ndarray, size: int) -> np.ndarray:
    """(H, W) float32: max - min of `d` over the size x size window around each pixel."""
    return cv2.morphologyEx(d, cv2.MORPH_GRADIENT, np.ones((size, size), np.uint8))


def disparity_edges(disparity: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) bool: the pixels whose 3 x 3 neighbourhood spans more than `jump` px of disparity
    (non-finite disparities count as 0)."""
    return _spread(_finite(disparity), 3) > np.float32(jump)


def edge_spread(disparity: np.ndarray, radius: int, jump: float) -> np.ndarray:
    """(H, W) float32 [px]: near an edge, the spread (max - min) of `disparity` within `radius` px.

    A pixel is on an edge where its 3 x 3 neighbourhood spans more than `jump` px; a pixel with an
    edge pixel within `radius` (square window of side 2 * radius + 1) gets that window's max - min,
    every other pixel 0.  Non-finite disparities count as 0.  radius 0 gives all zeros.
    """
    if disparity.ndim != 2:
        raise BackendError(f"edge_spread needs an (H, W) disparity, got shape {disparity.shape}")
    d = _finite(disparity)
    if radius == 0:
        return np.zeros(d.shape, np.float32)
    size = 2 * radius + 1
    near_edge = cv2.dilate(disparity_edges(d, jump).astype(np.uint8), np.ones((size, size), np.uint8)) > 0
    return np.where(near_edge, _spread(d, size), np.float32(0)).astype(np.float32)
