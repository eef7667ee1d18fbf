"""The classical baseline: OpenCV semi-global matching with a left-right consistency check."""

from __future__ import annotations

from dataclasses import asdict, dataclass

import cv2
import numpy as np

from stereonet.errors import BackendError

__all__ = ["SgbmConfig", "sgbm_disparity", "sgbm_both_views", "lr_check", "right_at_match", "num_disparities_for",
           "forget_last_match"]


@dataclass(frozen=True)
class SgbmConfig:
    """StereoSGBM settings (3-way mode), tuned for KITTI-like driving images.

    num_disparities: search range, px, a multiple of 16; None scales 192 px at KITTI's 1242 px width
    to the image width.  block_size: odd matching window.  P1/P2 are 8 and 32 * block_size**2 (the
    usual OpenCV choice for one channel).  lr_tolerance: px a left disparity may differ from the right
    view's disparity at its match before the pixel is marked invalid.
    """

    num_disparities: int | None = None
    block_size: int = 5
    uniqueness_ratio: int = 10
    speckle_window: int = 100
    speckle_range: int = 2
    pre_filter_cap: int = 63
    lr_tolerance: float = 1.0

    def __post_init__(self) -> None:
        nd = self.num_disparities
        if nd is not None and (nd <= 0 or nd % 16):
            raise BackendError(f"sgbm num_disparities must be a positive multiple of 16, got {nd}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise BackendError(f"sgbm block_size must be odd and >= 1, got {self.block_size}")
        if self.lr_tolerance < 0:
            raise BackendError(f"sgbm lr_tolerance must be >= 0, got {self.lr_tolerance}")

    def to_dict(self) -> dict:
        return asdict(self)


def num_disparities_for(width: int, num_disparities: int | None) -> int:
    """The search range for an image `width` px wide: 192 * width / 1242 rounded up to 16."""
    if num_disparities is not None:
        return num_disparities
    return max(16, int(np.ceil(192 * width / 1242 / 16)) * 16)


def _matcher(cfg: SgbmConfig, num: int) -> cv2.StereoSGBM:
    bs = cfg.block_size
    return cv2.StereoSGBM_create(
        minDisparity=0, numDisparities=num, blockSize=bs, P1=8 * bs * bs, P2=32 * bs * bs,
        disp12MaxDiff=-1,  # our own LR check below replaces OpenCV's one-sided one
        uniquenessRatio=cfg.uniqueness_ratio, speckleWindowSize=cfg.speckle_window,
        speckleRange=cfg.speckle_range, preFilterCap=cfg.pre_filter_cap,
        mode=cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    )


def right_at_match(disp_left: np.ndarray, disp_right: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The right view's disparity at each left pixel's match, d_R(round(x - d_L(x))), and where that
    match lies inside the image: ((H, W) float px, clamped to the border outside; (H, W) bool).

    disp_left / disp_right: (H, W) float px.  Shared by SGBM's left-right check (`lr_check`) and the
    network's left-right inconsistency (`stereonet.uncertainty.lr_inconsistency`).
    """
    h, w = disp_left.shape
    xs = np.arange(w)[None, :] - np.round(disp_left).astype(np.int64)
    inside = (xs >= 0) & (xs < w)
    return disp_right[np.arange(h)[:, None], np.clip(xs, 0, w - 1)], inside


def lr_check(disp_left: np.ndarray, disp_right: np.ndarray, tolerance: float) -> np.ndarray:
    """(H, W) bool: d_L(x) > 0 and |d_L(x) - d_R(round(x - d_L(x)))| <= tolerance.

    disp_left / disp_right: (H, W) float32 px, <= 0 where invalid.  Pixels whose match falls left of
    the right image are invalid too: the right camera never saw them.
    """
    d_r, inside = right_at_match(disp_left, disp_right)
    return (disp_left > 0) & inside & (d_r > 0) & (np.abs(disp_left - d_r) <= tolerance)


def sgbm_disparity(left: np.ndarray, right: np.ndarray, cfg: SgbmConfig) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB pair -> (disparity (H, W) float32 px, 0 where invalid; valid (H, W) bool).

    Matching runs on grey images (on KITTI it is both faster and more accurate than OpenCV's
    colour cost).  The right view's disparity comes from matching the mirrored pair, which OpenCV's
    matcher requires since it only searches in one direction.
    """
    d_l, d_r = sgbm_both_views(left, right, cfg)
    valid = lr_check(d_l, d_r, cfg.lr_tolerance)
    return np.where(valid, d_l, 0).astype(np.float32), valid


# The last pair matched in this process and its two disparity maps, as one tuple (swapped atomically):
# (left, right, cfg, d_left, d_right).  A labelling run scores its fused backend against SGBM on the
# same frame the backend has just matched; this one entry makes that second match free.
_LAST: tuple | None = None


def forget_last_match() -> None:
    """Drop the remembered pair, so the next `sgbm_both_views` matches again (benchmarks timing one frame)."""
    global _LAST
    _LAST = None


def sgbm_both_views(left: np.ndarray, right: np.ndarray, cfg: SgbmConfig) -> tuple[np.ndarray, np.ndarray]:
    """(H, W, 3) uint8 RGB pair -> the unchecked disparities of the left and of the right view,
    (H, W) float32 px each, negative where the matcher found no match (before the LR check).

    The same pair (equal pixels) and config as the previous call returns that call's maps again
    (read-only arrays) instead of matching twice: SGBM is deterministic, so the values are the same.
    """
    global _LAST
    if left.shape != right.shape or left.ndim != 3 or left.dtype != np.uint8:
        raise BackendError(f"sgbm needs two (H, W, 3) uint8 images of one size, got {left.shape} {right.shape}")
    last = _LAST
    if (last is not None and last[2] == cfg and last[0].shape == left.shape
            and np.array_equal(last[0], left) and np.array_equal(last[1], right)):
        return last[3], last[4]
    d_l, d_r = _match_both(left, right, cfg)
    d_l.flags.writeable = d_r.flags.writeable = False
    _LAST = (left.copy(), right.copy(), cfg, d_l, d_r)
    return d_l, d_r


def _match_both(left: np.ndarray, right: np.ndarray, cfg: SgbmConfig) -> tuple[np.ndarray, np.ndarray]:
    gl = cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)
    gr = cv2.cvtColor(right, cv2.COLOR_RGB2GRAY)
    num = num_disparities_for(left.shape[1], cfg.num_disparities)
    matcher = _matcher(cfg, num)
    # OpenCV returns fixed point with 4 fractional bits; negative = no match.
    d_l = matcher.compute(gl, gr).astype(np.float32) / 16.0
    d_r = matcher.compute(np.ascontiguousarray(gr[:, ::-1]), np.ascontiguousarray(gl[:, ::-1]))
    return d_l, np.ascontiguousarray(d_r[:, ::-1]).astype(np.float32) / 16.0
