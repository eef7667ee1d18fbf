"""A per-frame depth confidence without ground truth: how far a frame's depth can be trusted.

A dark tunnel, a noisy or blurred or over-exposed frame gives every backend a wrong depth, and
nothing in a labelling run says so.  This module sums up, for one frame and one backend's disparity,
signals that need no GT, each a share in [0, 1]:

- `exposure`: pixels of the left image neither crushed to black nor saturated;
- `texture`: pixels whose smoothed grey gradient is above `texture_gradient` (a matcher needs it);
- `sgbm_density`: SGBM's left-right agreement: the share of the frame where the matches of the two
  views agree;
- `photometric`: among the textured pixels with a disparity, those whose 7 x 7 patch matches the
  right image at that disparity (zero-mean normalised cross-correlation >= `zncc_min`), i.e. the
  backend's own depth explains the images;
- `agreement` (a backend with a network): of SGBM's left-right consistent matches, the share the
  network's disparity reproduces within `agree_px` (two independent matchers agreeing);
- `net_lr` (a backend with the network's right view): the share of the frame where the network's
  left and right views agree within `net_lr_px` at the match;
- `fill_consistency` (the sgbm backend, whose depth is SGBM's trusted matches with the holes filled
  along each row): 1 - `fill_jump_share` / `fill_jump_max`, clipped to [0, 1].  The row fill is
  where SGBM's errors are, and a wrong fill rarely agrees with the rows above and below it: a frame
  whose filled map jumps by a D1 error (> 3 px and > 5 %) between vertical neighbours, next to a
  hole, is one whose fill is wrong;
- `sharpness`: min(1, `sharpness_ratio` / `sharpness_ref`), the left image's finest detail against
  the next coarser band's (`sharpness_ratio`; a ratio, so exposure and contrast cancel).  A blurred
  frame (defocus, rain on the lens, motion) still matches everywhere, smoothly and wrongly: SGBM
  stays dense and the photometric match is high, so nothing else above says it.  A sharp camera
  frame sits at the cap (KITTI odometry frames: 0.64 to 0.67 against the reference 0.5), noise only
  raises the ratio, and the cap keeps it from being rewarded.

and maps them to one number, their weighted geometric mean `confidence = prod(term ** weight) ** (1 /
sum(weight))` (any one term near 0 pulls the frame down, however good the others are).  A term only
some backends compute (OPTIONAL_TERMS) is left out of the others' mean with its weight: the sgbm
backend has no network, so its terms leave `agreement` and `net_lr` out (NETWORK_TERMS); only the
sgbm backend row-fills SGBM's holes, so only its terms have `fill_consistency` (ROW_FILL_TERMS) and
the fused and stereonet confidences are as they were without it.  The terms are computed by
`confidence_terms`, the number by `frame_confidence` (pure).  The weights were chosen on synthetic
scenes with exact GT and degraded copies of them (`benchmarks/bench_confidence.py --synthetic ...
--fit`; `fill_consistency`: `benchmarks/fit_fill_consistency.py`), without the real GT frames, then
checked on the real GT frames (`benchmarks/bench_confidence.py`).
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import cv2
import numpy as np

from stereonet.errors import BackendError
from stereonet.evaluate import d1_exceeds

__all__ = ["ConfidenceConfig", "TERMS", "NETWORK_TERMS", "ROW_FILL_TERMS", "OPTIONAL_TERMS", "confidence_terms",
           "fill_jump_share", "fill_consistency", "frame_confidence", "sharpness_ratio", "zncc_at_disparity"]

TERMS = ("exposure", "texture", "sgbm_density", "photometric", "agreement", "net_lr", "fill_consistency",
         "sharpness")
# Terms only a backend with a network can compute; a backend without one (sgbm) leaves them out of
# its terms, and `frame_confidence` then leaves them and their weights out of the mean.
NETWORK_TERMS = ("agreement", "net_lr")
# Terms of a depth that is SGBM's trusted matches with its holes row-filled (the sgbm backend only).
ROW_FILL_TERMS = ("fill_consistency",)
OPTIONAL_TERMS = NETWORK_TERMS + ROW_FILL_TERMS


@dataclass(frozen=True)
class ConfidenceConfig:
    """How a frame's depth confidence is computed (stereonet.confidence).

    dark_level, bright_level: grey levels (0..255) at or below / at or above which a pixel counts
        as crushed / saturated (`exposure`).
    texture_gradient: grey levels per px of the 3 x 3-smoothed Sobel gradient above which a pixel
        counts as textured (`texture`, and the pixels `photometric` looks at).
    zncc_min: the 7 x 7 zero-mean normalised cross-correlation at or above which a pixel's disparity
        explains the pair (`photometric`).
    agree_px: px within which the network's disparity agrees with SGBM's trusted match (`agreement`).
    net_lr_px: px within which the network's left view and its right view agree at the match (`net_lr`).
    fill_jump_max: the `fill_jump_share` (a share of the frame's vertical pixel pairs) at which
        `fill_consistency` reaches 0.  Default 0.1.
    sharpness_ref: the `sharpness_ratio` at and above which `sharpness` is 1.  Default 0.5.
    weights: the weight of each term of TERMS in the geometric mean (0: not used).  Default
        (0.5, 0, 2, 0, 2, 2, 8, 1): exposure, SGBM density, agreement and the network's left-right
        consistency; the best worst-case Spearman rank correlation with D1-all over the three
        backends (ties within 0.005: the best mean) on 6 synthetic 1242x375 scenes (seed 2020) and
        48 degraded copies of them, shipped checkpoint (a grid of 0, 0.5, 1, 2 per term;
        `benchmarks/bench_confidence.py --synthetic runs/fusion-synth --fit`), chosen without the
        real GT frames.  Spearman there: fused 0.885, stereonet 0.895, sgbm 0.739.  And for the sgbm
        backend alone, `fill_consistency` with weight 8 (fill_jump_max 0.1): the best sgbm Spearman
        of a grid (weight 1 to 32, fill_jump_max 0.05, 0.1, 0.2) on all 12 synthetic scenes and
        their 96 copies (0.829 there, 0.762 without the term) among the points that keep the
        threshold rule 0.03 clear there, keep 20 real KITTI odometry frames without GT 0.03 above
        the threshold and 5 of them above their copies at each degradation's stronger level
        (`benchmarks/fit_fill_consistency.py`); chosen without the real GT frames, then checked on
        them (sgbm Spearman 0.804, 0.607 without).  And `sharpness` with weight 1 (sharpness_ref
        0.5), for every backend: the best worst-case Spearman over the three backends of a grid
        (weight 0, 0.5, 1, 2; sharpness_ref 0.3 to 0.6), every other weight held, on the 6
        synthetic scenes and 48 copies above (`benchmarks/fit_sharpness.py`), chosen without the
        real GT frames; the real GT frames were scored only after.
    """

    dark_level: int = 10
    bright_level: int = 245
    texture_gradient: float = 6.0
    zncc_min: float = 0.6
    agree_px: float = 3.0
    net_lr_px: float = 1.0
    fill_jump_max: float = 0.1
    sharpness_ref: float = 0.5
    weights: tuple[float, ...] = (0.5, 0.0, 2.0, 0.0, 2.0, 2.0, 8.0, 1.0)

    def __post_init__(self) -> None:
        if not 0 <= self.dark_level < self.bright_level <= 255:
            raise BackendError(f"confidence needs 0 <= dark_level < bright_level <= 255, got "
                               f"{self.dark_level}, {self.bright_level}")
        if not (math.isfinite(self.texture_gradient) and self.texture_gradient >= 0):
            raise BackendError(f"confidence texture_gradient must be a finite number >= 0, got {self.texture_gradient}")
        if not -1 <= self.zncc_min <= 1:
            raise BackendError(f"confidence zncc_min must be in [-1, 1], got {self.zncc_min}")
        for name in ("agree_px", "net_lr_px", "fill_jump_max", "sharpness_ref"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise BackendError(f"confidence {name} must be a finite number > 0, got {value!r}")
        weights = tuple(self.weights)
        if len(weights) != len(TERMS) or not all(math.isfinite(w) and w >= 0 for w in weights) or not any(weights):
            raise BackendError(f"confidence weights must be {len(TERMS)} finite numbers >= 0, not all 0 (one per term "
                               f"{', '.join(TERMS)}), got {self.weights!r}")
        object.__setattr__(self, "weights", tuple(float(w) for w in weights))

    def to_dict(self, row_filled: bool = True) -> dict:
        """The config as provenance: weights by term name.  row_filled=False (a backend whose depth
        is not SGBM's row fill: it never computes ROW_FILL_TERMS) leaves those terms' weight and
        `fill_jump_max` out, so that its provenance and a labelling run's config hash are what they
        were before the terms existed (its runs written then still resume)."""
        out = asdict(self)
        out["weights"] = dict(zip(TERMS, self.weights))
        if not row_filled:
            del out["fill_jump_max"]
            for name in ROW_FILL_TERMS:
                del out["weights"][name]
        return out


def frame_confidence(terms: dict[str, float], cfg: ConfidenceConfig) -> float:
    """confidence in [0, 1] = (prod over TERMS of clip(term, 0, 1) ** weight) ** (1 / sum of the
    weights used).  Terms with weight 0 may be missing; an OPTIONAL_TERMS term missing from `terms`
    (a backend without a network, or one that does not row-fill SGBM) is left out together with its
    weight.  Raises BackendError for any other missing weighted term, or a non-finite one."""
    value, total = 1.0, 0.0
    for name, weight in zip(TERMS, cfg.weights):
        if weight == 0 or (name in OPTIONAL_TERMS and name not in terms):
            continue
        term = terms.get(name)
        if term is None or not math.isfinite(term):
            raise BackendError(f"frame confidence needs a finite {name!r} term, got {term!r}")
        value *= min(1.0, max(0.0, float(term))) ** weight
        total += weight
    if total == 0:
        raise BackendError(f"frame confidence: no weighted term among {sorted(terms)} (weights {cfg.weights})")
    return float(value ** (1.0 / total))


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image


def _box(a: np.ndarray, size: int) -> np.ndarray:
    return cv2.boxFilter(a, cv2.CV_32F, (size, size), borderType=cv2.BORDER_REFLECT)


def zncc_at_disparity(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, size: int = 7) -> np.ndarray:
    """(H, W) float32 zero-mean normalised cross-correlation of each left pixel's size x size patch
    with the right image sampled at x - disparity (bilinear along the row); 0 where either patch is
    flat.  left, right: (H, W) grey (any numeric dtype); disparity: (H, W) float px."""
    h, w = disparity.shape
    xs = np.arange(w, dtype=np.float32)[None, :] - np.where(np.isfinite(disparity), disparity, 0).astype(np.float32)
    ys = np.broadcast_to(np.arange(h, dtype=np.float32)[:, None], (h, w))
    warped = cv2.remap(right.astype(np.float32), np.ascontiguousarray(xs), np.ascontiguousarray(ys),
                       cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    a = left.astype(np.float32)
    ma, mb = _box(a, size), _box(warped, size)
    va = _box(a * a, size) - ma * ma
    vb = _box(warped * warped, size) - mb * mb
    cov = _box(a * warped, size) - ma * mb
    denom = np.sqrt(np.maximum(va, 0) * np.maximum(vb, 0))
    return np.where(denom > 1e-3, cov / np.maximum(denom, 1e-3), 0).astype(np.float32)


def sharpness_ratio(image: np.ndarray) -> float:
    """The finest detail of an image ((H, W) grey or (H, W, 3) RGB, taken grey) against the next band:
    mean |g - G1 * g| / mean |G1 * g - G3 * g|, G_s a Gaussian blur of sigma s px (0 for a flat image:
    a second band under 0.001 grey levels).  Exposure and contrast scale both bands alike and cancel;
    a blur removes the first band before the second; noise adds to the first."""
    g = _grey(image).astype(np.float32)
    b1 = cv2.GaussianBlur(g, (0, 0), 1.0)
    b3 = cv2.GaussianBlur(g, (0, 0), 3.0)
    coarse = float(np.mean(np.abs(b1 - b3)))
    return float(np.mean(np.abs(g - b1))) / coarse if coarse > 1e-3 else 0.0


def fill_jump_share(disparity: np.ndarray, holes: np.ndarray) -> float:
    """The share of the (H - 1) x W vertically adjacent pixel pairs, at least one of them in `holes`,
    whose disparities differ by a D1 error (> 3 px and > 5 % of the larger one: `d1_exceeds`).

    disparity: (H, W) float px, a row-filled map (every pixel answered); holes: (H, W) bool, the
    pixels the fill set.  A fill that is right continues the rows above and below it; a wrong one
    (a noisy match copied along the row, a background carried across a slanted surface) breaks off.
    Jumps between two matched pixels (mostly real depth edges) are not counted."""
    if disparity.shape != holes.shape or disparity.ndim != 2:
        raise BackendError(f"fill_jump_share needs a (H, W) disparity and a holes mask of its size, got "
                           f"{disparity.shape}, {holes.shape}")
    if disparity.shape[0] < 2:
        return 0.0
    a, b = disparity[1:].astype(np.float32), disparity[:-1].astype(np.float32)
    jump = d1_exceeds(np.abs(a - b), np.maximum(a, b))
    return float(np.mean(jump & (holes[1:] | holes[:-1])))


def fill_consistency(share: float, fill_jump_max: float) -> float:
    """The `fill_consistency` term of a frame whose `fill_jump_share` is `share`: 1 - share / fill_jump_max,
    clipped to [0, 1]."""
    return min(1.0, max(0.0, 1.0 - share / fill_jump_max))


def confidence_terms(left: np.ndarray, right: np.ndarray, disparity: np.ndarray, valid: np.ndarray,
                     sgbm_trusted: np.ndarray, cfg: ConfidenceConfig, sgbm: np.ndarray | None = None,
                     net: np.ndarray | None = None, net_right: np.ndarray | None = None,
                     row_filled: bool = False) -> dict[str, float]:
    """The terms (TERMS) of one frame, each a share in [0, 1].

    left, right: (H, W, 3) uint8 RGB (or (H, W) grey); disparity: (H, W) float px of the left view
    (the backend's); valid: (H, W) bool where it answered; sgbm_trusted: (H, W) bool, SGBM's
    left-right consistent pixels; sgbm: (H, W) float px, SGBM's disparity (read where trusted);
    net, net_right: (H, W) float px, the network's disparity of the left and the right view.
    `agreement` (needs sgbm and net) and `net_lr` (needs net and net_right) are left out of the
    result when their inputs are None (a backend without a network).  row_filled: `disparity` is
    SGBM's trusted matches with the other pixels filled along their rows (the sgbm backend's
    depth); only then is `fill_consistency` computed (on the pixels outside sgbm_trusted).
    """
    gl, gr = _grey(left), _grey(right)
    if gl.shape != disparity.shape or gr.shape != gl.shape or valid.shape != gl.shape or sgbm_trusted.shape != gl.shape:
        raise BackendError(f"confidence needs images, disparity and masks of one size, got {gl.shape}, {gr.shape}, "
                           f"{disparity.shape}, {valid.shape}, {sgbm_trusted.shape}")
    for name, a in (("sgbm", sgbm), ("net", net), ("net_right", net_right)):
        if a is not None and a.shape != gl.shape:
            raise BackendError(f"confidence needs {name} of the images' size {gl.shape}, got {a.shape}")
    exposure = float(np.mean((gl > cfg.dark_level) & (gl < cfg.bright_level)))
    smooth = cv2.GaussianBlur(gl.astype(np.float32), (3, 3), 0)
    gx, gy = cv2.Sobel(smooth, cv2.CV_32F, 1, 0, ksize=3) / 8, cv2.Sobel(smooth, cv2.CV_32F, 0, 1, ksize=3) / 8
    textured = np.hypot(gx, gy) > np.float32(cfg.texture_gradient)
    texture = float(textured.mean())
    density = float(sgbm_trusted.mean())
    look = textured & valid & np.isfinite(disparity)
    if look.any():
        zncc = zncc_at_disparity(gl, gr, np.where(valid, disparity, 0))
        photometric = float(np.mean(zncc[look] >= np.float32(cfg.zncc_min)))
    else:
        photometric = 0.0
    out = {"exposure": exposure, "texture": texture, "sgbm_density": density, "photometric": photometric,
           "sharpness": min(1.0, sharpness_ratio(gl) / cfg.sharpness_ref)}
    if sgbm is not None and net is not None:
        # Of SGBM's trusted matches (right on all but a few % of them on KITTI), the share the network
        # reproduces: a frame where the two independent matchers agree is one where both work.
        out["agreement"] = (float(np.mean(np.abs(net[sgbm_trusted] - sgbm[sgbm_trusted]) <= cfg.agree_px))
                            if sgbm_trusted.any() else 0.0)
    if net is not None and net_right is not None:
        h, w = net.shape
        xs = np.arange(w)[None, :] - np.round(net).astype(np.int64)
        inside = (xs >= 0) & (xs < w)
        at = net_right[np.arange(h)[:, None], np.clip(xs, 0, w - 1)]
        out["net_lr"] = float(np.mean(inside & (np.abs(at - net) <= cfg.net_lr_px)))
    if row_filled:
        share = fill_jump_share(np.where(np.isfinite(disparity), disparity, 0), ~sgbm_trusted)
        out["fill_consistency"] = fill_consistency(share, cfg.fill_jump_max)
    return out
