"""Colourised disparity pictures (cv2 only), for a look at a backend's output."""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["colorize_disparity"]


def colorize_disparity(disp: np.ndarray, valid: np.ndarray | None = None, max_disp: float | None = None) -> np.ndarray:
    """(H, W) float px -> (H, W, 3) uint8 RGB (turbo colour map, near = warm); invalid pixels black.

    max_disp: the value mapped to the top of the colour map (default: 99th percentile of valid d),
    so that two pictures with the same max_disp are comparable.
    """
    valid = (disp > 0) if valid is None else valid
    if max_disp is None:
        max_disp = float(np.percentile(disp[valid], 99)) if valid.any() else 1.0
    scaled = np.clip(disp / max(max_disp, 1e-6), 0, 1)
    bgr = cv2.applyColorMap((scaled * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    bgr[~valid] = 0
    return bgr[..., ::-1].copy()
