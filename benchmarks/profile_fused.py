"""Where a `labels --depth fused` frame spends its time, step by step, on one core.

    python benchmarks/profile_fused.py MANIFEST_OR_ROOT --checkpoint runs/stereonet-real/stereonet.pt --frames 5

Runs the steps of the fused backend (pipeline.depth.backends.FusedBackend) and of the labelling
(pipeline.labelling.work) one by one on the first FRAMES frames and prints, per step, the median
milliseconds per frame of wall-clock and of this process's CPU time (CPU time is what a worker
costs on a shared machine; wall time is what a user waits).  SGBM, the network and the sigma are
timed as FusedBackend calls them; the whole backend call and the labelling FrameWork are timed as
well, so the parts can be checked against the whole.  torch and OpenCV run on --threads threads.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from labels.config import LabelConfig
from labels.errors import FrameError
from pipeline.depth.backends import FusedBackend
from pipeline.labelling.work import FrameWork, target_size
from pipeline.inputs.manifest import manifest_or_root
from stereonet.evaluate import fill_invalid
from stereonet.sgbm import forget_last_match, lr_check, sgbm_both_views
from stereonet.uncertainty import lr_inconsistency


def _timed(out: dict, step: str, fn, *args):
    wall, cpu = time.perf_counter(), time.process_time()
    value = fn(*args)
    out.setdefault(step, []).append((time.perf_counter() - wall, time.process_time() - cpu))
    return value


def profile(source: str, checkpoint: str, frames: int) -> dict[str, dict[str, float]]:
    manifest = manifest_or_root(source)
    backend = FusedBackend(checkpoint, "cpu")
    rows = manifest.rows.to_dict("records")
    config = LabelConfig()
    target = target_size([(int(r["width"]), int(r["height"])) for r in rows], config)
    work = FrameWork(manifest.load_frame, backend, rows, config, target, False, (FrameError,))
    times: dict[str, list] = {}
    work(0)  # warm-up: first-call allocations of torch and oneDNN
    for i in range(min(frames, len(rows))):
        frame = _timed(times, "read", manifest.load_frame, i)
        d_l, d_r = _timed(times, "sgbm (both views)", sgbm_both_views, frame.left, frame.right, backend.sgbm.cfg)
        _timed(times, "sgbm lr check", lr_check, d_l, d_r, backend.sgbm.cfg.lr_tolerance)
        net = _timed(times, "network, left pass", backend.net, frame)
        right = _timed(times, "network, mirrored pass", backend.net.right_disparity, frame.left, frame.right)
        _timed(times, "lr inconsistency", lr_inconsistency, net.disparity, right)
        _timed(times, "fill", fill_invalid, net.disparity, net.valid)
        forget_last_match()  # the last match is kept for reuse; these two are timed from scratch
        _timed(times, "whole backend", backend, frame)
        forget_last_match()
        outcome = _timed(times, "whole labelling frame", work, i)
        for step, seconds in outcome.seconds.items():
            times.setdefault(f"labelling: {step}", []).append((seconds, float("nan")))
    return {step: {"wall_ms": 1000 * statistics.median(w for w, _ in v),
                   "cpu_ms": 1000 * statistics.median(c for _, c in v) if not np.isnan(v[0][1]) else None}
            for step, v in times.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("source", help="manifest CSV or KITTI root")
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--frames", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", type=Path, help="also write the table as JSON here")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    table = profile(args.source, args.checkpoint, args.frames)
    print(f"{'step':32s} {'wall ms':>9s} {'cpu ms':>9s}")
    for step, row in table.items():
        cpu = f"{row['cpu_ms']:9.1f}" if row["cpu_ms"] is not None else f"{'':9s}"
        print(f"{step:32s} {row['wall_ms']:9.1f} {cpu}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(table, indent=1) + "\n")


if __name__ == "__main__":
    main()
