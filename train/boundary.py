"""Boundary score: IoU restricted to the pixels near a class boundary of the reference map.

The quadtree's claim is fine detail where it matters (object edges) at low cost, and whole-image
IoU hides edges behind large uniform areas, so `eval` also scores the boundary band:

    band(ref, w) = valid reference pixels p with a pixel q of a *different* valid class at
                   Chebyshev distance <= w (q in the (2w + 1) x (2w + 1) square around p)

i.e. a strip of w pixels on each side of every class boundary (2w wide in all).  Ignore pixels
(255) are neither in the band nor a boundary: a class next to missing depth is not an edge the
network could see.  The default width is BOUNDARY_WIDTH_PX = 3 pixels at the evaluated resolution.
On the band, the usual confusion matrix gives per-class IoU and their mean (labels.metrics).
"""

from __future__ import annotations

import cv2
import numpy as np

from labels.metrics import IGNORE, NUM_CLASSES, confusion_matrix

__all__ = ["BOUNDARY_WIDTH_PX", "boundary_band", "boundary_confusion"]

BOUNDARY_WIDTH_PX = 3


def boundary_band(ref: np.ndarray, width: int = BOUNDARY_WIDTH_PX) -> np.ndarray:
    """(H, W) bool band of `width` px around the class boundaries of one reference map (H, W) uint8.

    ref values 0..NUM_CLASSES-1 or IGNORE; width >= 1 pixels (Chebyshev distance).
    """
    ref = np.asarray(ref)
    if ref.ndim != 2:
        raise ValueError(f"boundary_band: reference must be (H, W), got shape {ref.shape}")
    if width < 1:
        raise ValueError(f"boundary width {width} px: must be >= 1")
    kernel = np.ones((2 * width + 1, 2 * width + 1), np.uint8)
    present = np.zeros(ref.shape, np.int32)  # number of classes in each pixel's square
    for c in range(NUM_CLASSES):
        mask = (ref == c).astype(np.uint8)
        if mask.any():
            # cv2.dilate pads with the minimum (0) outside the image: no class appears from the border.
            present += cv2.dilate(mask, kernel, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    return (present >= 2) & (ref != IGNORE)


def boundary_confusion(pred: np.ndarray, ref: np.ndarray, width: int = BOUNDARY_WIDTH_PX) -> np.ndarray:
    """(NUM_CLASSES + 1, NUM_CLASSES) int64 confusion (labels.metrics layout) over the boundary band.

    pred, ref: (H, W) or (B, H, W) integer maps of the same shape; each frame gets its own band.
    """
    pred, ref = np.asarray(pred), np.asarray(ref)
    if pred.shape != ref.shape:
        raise ValueError(f"prediction shape {pred.shape} != reference shape {ref.shape}")
    if ref.ndim == 2:
        pred, ref = pred[None], ref[None]
    total = np.zeros((NUM_CLASSES + 1, NUM_CLASSES), np.int64)
    for p, r in zip(pred, ref):
        band = boundary_band(r, width)
        total += confusion_matrix(p[band], r[band])
    return total
