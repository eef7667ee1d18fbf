"""Proxy targets for learning a new domain without labels: SGBM's trusted matches.

Tonioni et al. (ICCV 2017, "Unsupervised adaptation for deep stereo") adapt a network to a new
domain by regressing a classical matcher's disparities on the pixels a confidence measure trusts.
Here the matcher is the SGBM baseline and the confidence its left-right consistency check: on
real KITTI it is wrong on only 2-3 % of the pixels it keeps, but keeps only 57-65 % of them, so
the network learns the domain where SGBM is sure and fills the rest from the photometric loss.
"""

from __future__ import annotations

import numpy as np
from tqdm import tqdm

from stereonet.sgbm import SgbmConfig, sgbm_disparity

__all__ = ["proxy_disparities", "proxy_stack"]


def proxy_disparities(left: np.ndarray, right: np.ndarray, cfg: SgbmConfig) -> tuple[np.ndarray, np.ndarray]:
    """Trusted SGBM disparities of both views of one pair, (H, W) float32 px each, 0 = untrusted.

    left, right: (H, W, 3) uint8 RGB.  The right view's map comes from the mirrored pair
    (flip(right), flip(left)), flipped back: it is the target of the mirrored training samples.
    """
    d_left, _ = sgbm_disparity(left, right, cfg)
    d_mirror, _ = sgbm_disparity(np.ascontiguousarray(right[:, ::-1]), np.ascontiguousarray(left[:, ::-1]), cfg)
    return d_left, np.ascontiguousarray(d_mirror[:, ::-1])


def proxy_stack(lefts: list[np.ndarray], rights: list[np.ndarray], cfg: SgbmConfig,
                show_progress: bool = True) -> np.ndarray:
    """(N, 2, H, W) float32: channel 0 the left view's proxy, 1 the right view's, for every pair."""
    out = [np.stack(proxy_disparities(l, r, cfg)) for l, r in
           tqdm(list(zip(lefts, rights)), desc="sgbm proxies", unit="pair", disable=not show_progress)]
    return np.stack(out).astype(np.float32)
