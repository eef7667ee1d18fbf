"""Segmentation metrics of the paper's tables, computed from a confusion matrix.

Classes: 0 ground, 1 close, 2 middle, 3 far (`NUM_CLASSES = 4`); reference pixels equal to
`IGNORE = 255` (no valid depth) are excluded everywhere.  A predicted value outside 0..3 (a mixed
node left unresolved, say) is counted in an extra "other" row, so it costs the reference class
its IoU instead of silently vanishing.

Conventions:
- `confusion[p, r]`: pixels predicted p whose reference is r; shape (NUM_CLASSES + 1, NUM_CLASSES),
  row NUM_CLASSES = "other".  int64.
- IoU_c = TP / (TP + FP + FN) = C[c, c] / (row_c + col_c - C[c, c]); mIoU over classes present in
  the reference or the prediction (a class absent from both has undefined IoU, reported as NaN and
  left out of the mean).
- Table II: each prediction row in percent of that row's pixels (a row sums to 100).
"""

from __future__ import annotations

import numpy as np

from labels.classes import CLASS_NAMES, IGNORE, NUM_CLASSES

__all__ = ["CLASS_NAMES", "NUM_CLASSES", "IGNORE", "confusion_matrix", "iou_per_class", "mean_iou",
           "confusion_percent_by_row", "pixel_accuracy", "level_distribution"]



def confusion_matrix(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """(NUM_CLASSES + 1, NUM_CLASSES) int64 counts of [predicted, reference] over valid reference pixels.

    pred, ref: integer arrays of the same shape (any dims), ref in {0..3, 255}.
    """
    pred = np.asarray(pred)
    ref = np.asarray(ref)
    if pred.shape != ref.shape:
        raise ValueError(f"prediction shape {pred.shape} != reference shape {ref.shape}")
    valid = ref != IGNORE
    r = ref[valid].astype(np.int64)
    if r.size and (r.min() < 0 or r.max() >= NUM_CLASSES):
        raise ValueError(f"reference values must be 0..{NUM_CLASSES - 1} or {IGNORE}, got {np.unique(r)}")
    p = pred[valid].astype(np.int64)
    p = np.where((p >= 0) & (p < NUM_CLASSES), p, NUM_CLASSES)
    counts = np.bincount(p * NUM_CLASSES + r, minlength=(NUM_CLASSES + 1) * NUM_CLASSES)
    return counts.reshape(NUM_CLASSES + 1, NUM_CLASSES)


def iou_per_class(confusion: np.ndarray) -> np.ndarray:
    """(NUM_CLASSES,) float64 IoU per class; NaN where the class is in neither prediction nor reference."""
    c = np.asarray(confusion, dtype=np.float64)
    tp = np.diag(c[:NUM_CLASSES, :NUM_CLASSES])
    union = c[:NUM_CLASSES, :].sum(axis=1) + c.sum(axis=0) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / np.where(union > 0, union, 1), np.nan)


def mean_iou(confusion: np.ndarray) -> float:
    """Mean of the defined per-class IoUs (NaN if none is defined)."""
    iou = iou_per_class(confusion)
    return float(np.nanmean(iou)) if np.isfinite(iou).any() else float("nan")


def pixel_accuracy(confusion: np.ndarray) -> float:
    """Fraction of valid reference pixels predicted correctly (NaN with no valid pixel)."""
    c = np.asarray(confusion, dtype=np.float64)
    total = c.sum()
    return float(np.trace(c[:NUM_CLASSES]) / total) if total > 0 else float("nan")


def confusion_percent_by_row(confusion: np.ndarray) -> np.ndarray:
    """Table II: (NUM_CLASSES + 1, NUM_CLASSES) float64, each prediction row in percent (NaN if empty)."""
    c = np.asarray(confusion, dtype=np.float64)
    rows = c.sum(axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(rows > 0, 100.0 * c / np.where(rows > 0, rows, 1), np.nan)


def level_distribution(leaf_area: np.ndarray) -> np.ndarray:
    """Table III: percent of image area covered by leaves of each level.

    leaf_area: (L,) or (N, L) pixel counts per level (columns coarse to fine: Q5 first), summed
    over frames when 2-D.  Returns (L,) float64 summing to 100 (NaN if the total is 0).
    """
    a = np.asarray(leaf_area, dtype=np.float64)
    if a.ndim == 2:
        a = a.sum(axis=0)
    total = a.sum()
    return 100.0 * a / total if total > 0 else np.full_like(a, np.nan)
