"""Scoring a labelling run's depth backend on the run's own frames that carry GT disparity.

A `labels` run knows, for every frame with GT (KITTI stereo 2015/2012, raw with LiDAR, synthetic
scenes), how far its backend's disparity is from the truth.  A sample of them (the first
`LabelRunConfig.score_per_shard` frames with GT of each shard) gets a score row,
stored with the frame's shard (attribute `depth_scores`, so a resumed run keeps the scores of
the shards it keeps) and summed up in index.json (`depth_scores`, `quality_gates`).  Beside the
backend, SGBM is scored on the same frames when the backend is neither SGBM nor GT: the depth gate
(pipeline.report.quality_gates) compares the two.  Metrics as in `stereonet eval` (pixels the backend
leaves invalid are filled KITTI-style first), on the full frame before the labelling crop.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Iterable

import numpy as np

from pipeline.base.frames import StereoFrame
from pipeline.report.quality_gates import GateResult, depth_gate
from stereonet.evaluate import frame_metrics

__all__ = ["DepthScorer", "SCORED", "summarize_scores", "labels_gates", "evaluate_frames"]

SCORED = ("epe", "d1_all", "density")  # EPE px, D1-all and density fractions


class DepthScorer:
    """Callable (frame, backend result) -> score row {"backend": {...}, "sgbm": {...}} or None.

    None for frames without GT and for the `gt` backend (scoring GT against itself says nothing).
    with_sgbm: also run SGBM on the frame (costs one SGBM pass per GT frame; skipped when the
    backend is SGBM itself).
    """

    def __init__(self, backend_name: str, with_sgbm: bool = True) -> None:
        self.backend_name = backend_name
        self.enabled = backend_name != "gt"
        self.sgbm = None
        if self.enabled and with_sgbm and backend_name != "sgbm":
            from pipeline.depth.backends import SgbmBackend  # the default SGBM, as `stereonet eval --backend sgbm`

            self.sgbm = SgbmBackend()

    def __call__(self, frame: StereoFrame, result: Any) -> dict[str, dict[str, float]] | None:
        gt = frame.gt_disparity
        if not self.enabled or gt is None or not (gt > 0).any():
            return None

        def score(disparity: np.ndarray, valid: np.ndarray) -> dict[str, float]:
            metrics = frame_metrics(disparity, valid, gt, None, None)
            return {k: round(float(metrics[k]), 6) for k in SCORED}

        row = {"backend": score(result.disparity, result.valid)}
        if self.sgbm is not None:
            ref = self.sgbm(frame)
            row["sgbm"] = score(ref.disparity, ref.valid)
        return row


def summarize_scores(rows: list[list[Any]], backend_name: str) -> dict[str, Any] | None:
    """Mean per metric over [frame_id, row] pairs -> {"backend_name", "frames", "backend": {...},
    "sgbm": {...} (only when every row has it)}; None when no frame was scored."""
    rows = [r for _, r in rows if r]
    if not rows:
        return None
    out: dict[str, Any] = {"backend_name": backend_name, "frames": len(rows)}
    for who in ("backend", "sgbm"):
        if all(who in r for r in rows):
            out[who] = {k: float(np.nanmean([r[who][k] for r in rows])) for k in SCORED}
    return out


def labels_gates(summary: dict[str, Any] | None) -> list[GateResult]:
    """The depth gate of a labels run from its summary ([] when nothing was scored or SGBM is the backend)."""
    if not summary or "sgbm" not in summary:
        return []
    backend = {**summary["backend"], "frames": summary["frames"]}
    return [depth_gate(backend, {**summary["sgbm"], "frames": summary["frames"]}, name=summary["backend_name"])]


def evaluate_frames(frames: Iterable[StereoFrame], backend: Callable, metric_depth: bool = True) -> list[dict[str, Any]]:
    """One row per frame with GT: frame_id, METRICS (seconds = the backend's wall time).

    Frames without GT disparity are skipped (there is nothing to score them against).
    """
    rows = []
    for frame in frames:
        if frame.gt_disparity is None or not (frame.gt_disparity > 0).any():
            continue
        t0 = time.perf_counter()
        result = backend(frame)
        seconds = time.perf_counter() - t0
        calib = (frame.calib.fx, frame.calib.baseline) if metric_depth else (None, None)
        rows.append({"frame_id": frame.frame_id,
                     **frame_metrics(result.disparity, result.valid, frame.gt_disparity, *calib),
                     "seconds": seconds})
    return rows
