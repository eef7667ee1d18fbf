"""Depth evaluation against ground truth: KITTI-style disparity errors and monocular-style depth errors.

Pixels a backend marks invalid are filled before scoring, as the KITTI devkit does (each invalid
run of a row takes the smaller, i.e. farther, of its two valid neighbours), so a backend cannot
look better by refusing hard pixels; `density` reports how much it actually returned.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["fill_invalid", "d1_exceeds", "disparity_metrics", "depth_metrics", "frame_metrics",
           "summarize", "METRICS", "MAX_DEPTH"]

MAX_DEPTH = 80.0  # m: the usual cap of KITTI depth evaluation
METRICS = ["epe", "d1_all", "bad1", "bad2", "bad3", "density", "abs_rel", "rmse", "delta1", "seconds"]


def fill_invalid(disp: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """(H, W) float32 disparity with each invalid pixel set to min(left, right valid neighbour in its
    row); a run touching the image border takes its one neighbour; a row with none stays 0."""
    h, w = disp.shape
    cols = np.broadcast_to(np.arange(w), (h, w))
    last = np.maximum.accumulate(np.where(valid, cols, -1), axis=1)  # nearest valid at or left of x
    nxt = np.minimum.accumulate(np.where(valid, cols, w)[:, ::-1], axis=1)[:, ::-1]  # at or right of x
    rows = np.arange(h)[:, None]
    left_v = np.where(last >= 0, disp[rows, np.clip(last, 0, w - 1)], np.inf)
    right_v = np.where(nxt < w, disp[rows, np.clip(nxt, 0, w - 1)], np.inf)
    fill = np.minimum(left_v, right_v)
    fill = np.where(np.isfinite(fill), fill, 0)
    return np.where(valid, disp, fill).astype(np.float32)


def d1_exceeds(err: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """bool, elementwise: a disparity error `err` (px, >= 0) is a D1 error against `reference` (px):
    more than 3 px and more than 5 % of it (KITTI's D1 outlier).  Computed in err's dtype."""
    return (err > 3) & (err > 0.05 * reference)


def disparity_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """EPE (px), D1-all (error > 3 px and > 5 % of GT), bad-1/2/3 (error > k px), fractions in [0, 1],
    over the pixels with GT (gt > 0).  pred, gt: (H, W) float px."""
    mask = gt > 0
    if not mask.any():
        return {k: float("nan") for k in ("epe", "d1_all", "bad1", "bad2", "bad3")}
    err = np.abs(pred[mask] - gt[mask])
    return {
        "epe": float(err.mean()),
        "d1_all": float(d1_exceeds(err, gt[mask]).mean()),
        "bad1": float((err > 1).mean()),
        "bad2": float((err > 2).mean()),
        "bad3": float((err > 3).mean()),
    }


def depth_metrics(pred_disp: np.ndarray, gt: np.ndarray, fx: float, baseline: float) -> dict[str, float]:
    """abs rel, RMSE (m) and delta < 1.25 (fraction) of Z = fx * B / d, over GT pixels with GT depth in
    (0, MAX_DEPTH]; predicted depth clipped to [1e-3, MAX_DEPTH] (a zero disparity is infinitely far)."""
    mask = gt > 0
    gt_z = np.where(mask, fx * baseline / np.maximum(gt, 1e-6), 0)
    mask &= gt_z <= MAX_DEPTH
    if not mask.any():
        return {"abs_rel": float("nan"), "rmse": float("nan"), "delta1": float("nan")}
    pz = np.clip(fx * baseline / np.maximum(pred_disp[mask], 1e-6), 1e-3, MAX_DEPTH)
    gz = gt_z[mask]
    ratio = np.maximum(pz / gz, gz / pz)
    return {
        "abs_rel": float(np.mean(np.abs(pz - gz) / gz)),
        "rmse": float(np.sqrt(np.mean((pz - gz) ** 2))),
        "delta1": float(np.mean(ratio < 1.25)),
    }


def frame_metrics(disp: np.ndarray, valid: np.ndarray, gt: np.ndarray, fx: float | None,
                  baseline: float | None) -> dict[str, float]:
    """All METRICS but `seconds` for one frame; depth metrics are NaN when fx/baseline are None
    (data without metric calibration, e.g. Middlebury)."""
    filled = fill_invalid(disp, valid)
    out = disparity_metrics(filled, gt)
    out["density"] = float(valid[gt > 0].mean()) if (gt > 0).any() else float("nan")
    if fx is None or baseline is None:
        out.update(abs_rel=float("nan"), rmse=float("nan"), delta1=float("nan"))
    else:
        out.update(depth_metrics(filled, gt, fx, baseline))
    return out


def summarize(rows: list[dict[str, Any]]) -> dict[str, float]:
    """Mean of each metric over frames (NaN entries ignored), plus `frames`."""
    out: dict[str, float] = {"frames": len(rows)}
    for k in METRICS:
        vals = np.array([r[k] for r in rows], dtype=np.float64)
        out[k] = float(np.nanmean(vals)) if len(vals) and np.isfinite(vals).any() else float("nan")
    return out
