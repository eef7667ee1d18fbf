"""How much of the labels' disagreement with `--depth gt` labels is the road plane's, on each real GT frame.

The labels of a frame come from its depth and from one road plane fitted to that depth
(`labels.ground.fit_ground`, RANSAC).  This scores, per KITTI GT frame, the fused labels three ways
against the labels of the GT depth (with their own plane), as pixel mIoU over the pixels both label:

- `fitted`: the fused depth with the plane fitted to it, what `labels --depth fused` does;
- `gt plane`: the same fused depth with the GT depth's plane (an oracle: the plane's share of the gap);
- `seeds`: the spread of `fitted` over RANSAC seeds 0..N-1 (the fit's own luck);
- `reference seeds`: the GT depth's own labels with RANSAC seeds 1..N-1 scored against seed 0's, the
  reference the leaf mIoU is measured against (its noise floor: the reference fits a plane too).

It also prints each plane (camera height, pitch, roll); `--figure PNG` draws, per frame, the left
image, the GT depth's labels, the fused labels, and the fused depth's height above the GT depth's plane.  Pixels, not painted quadtree leaves: this
isolates the plane and is not the leaf mIoU of `bench_default_labels.py`.  The GT only scores.

    python benchmarks/bench_ground_plane.py [--checkpoint CKPT] [--seeds 7] [--figure PNG]
        [--out benchmarks/out/ground_plane.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from labels.config import LabelConfig
from labels.classes import IGNORE
from labels.ground import GroundFit, frame_seed, height_rate
from labels.metrics import confusion_matrix, mean_iou
from labels.segment import segment, segment_depth
from pipeline.base.draw import colourise, save_png, tile, titled
from pipeline.base.io_utils import atomic_write_text
from pipeline.depth.backends import depth_from_disparity, make_backend
from pipeline.depth.registry import BACKEND_SPECS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import KITTI_FRAMES, load_real_frame  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "ground_plane.json"


def plane_summary(fit: GroundFit) -> dict[str, float]:
    """Camera height [m], pitch and roll [deg] of a fitted road plane (n_x, n_y, n_z, d)."""
    return {"height_m": round(fit.camera_height, 4), "pitch_deg": round(math.degrees(math.asin(fit.plane[2])), 3),
            "roll_deg": round(math.degrees(math.asin(fit.plane[0])), 3)}


PANEL = (440, 134)  # W, H of each figure panel (the frames differ in size by a few pixels)
HEIGHT_RANGE = 0.2  # the height panel's colours span +-20 cm around the GT depth's plane


def height_panel(depth: np.ndarray, calib, plane: np.ndarray) -> np.ndarray:
    """(H, W, 3) RGB: each finite depth pixel's height above `plane` (blue below, green on it, red
    HEIGHT_RANGE or more above; a kerb 10 to 15 cm high shows yellow to orange), black elsewhere."""
    rate, offset = height_rate(calib, plane, np.float64)
    finite = np.isfinite(depth)
    above = -(np.where(finite, depth, 0.0) * rate + offset)
    grey = np.clip((above / HEIGHT_RANGE + 1) * 127.5, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
    rgb[~finite] = 0
    return rgb


def figure_row(name: str, frame, ref: np.ndarray, label: np.ndarray, height: np.ndarray) -> list[np.ndarray]:
    def panel(rgb: np.ndarray, title: str) -> np.ndarray:
        return titled(cv2.resize(rgb, PANEL, interpolation=cv2.INTER_NEAREST), title)
    return [panel(frame.left, name), panel(colourise(ref), "GT depth's labels (the reference)"),
            panel(colourise(label), "fused labels, own plane"),
            panel(height, f"fused height above the reference plane, +-{HEIGHT_RANGE * 100:.0f} cm")]


def score_frame(name: str, backend, seeds: int, figure: bool = False) -> dict:
    frame = load_real_frame(name)
    fused = backend(frame)
    gt = depth_from_disparity(frame.gt_disparity, frame.gt_disparity > 0, frame.calib.fx, frame.calib.baseline)
    ref_cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["gt"].disparity_tolerance)
    ref, ref_fit = segment_depth(gt.depth, gt.valid, frame.calib, ref_cfg, seed=frame_seed(frame.frame_id))
    cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["fused"].disparity_tolerance)

    def score(label: np.ndarray) -> float:
        """Pixel mIoU against the GT labels, over the GT pixels both label."""
        return mean_iou(confusion_matrix(label, np.where(gt.valid & (label != IGNORE), ref, IGNORE)))

    # Seed k: what the labels stage does (segment_depth) with the frame's seed + k.
    fitted = [segment_depth(fused.depth, fused.valid, frame.calib, cfg, frame_seed(frame.frame_id) + k, fused.uncertainty)
              for k in range(seeds)]
    by_seed = [score(label) for label, _ in fitted]
    oracle = segment(fused.depth, fused.valid, frame.calib, ref_fit.plane, cfg, fused.uncertainty)
    by_ref_seed = [score(segment_depth(gt.depth, gt.valid, frame.calib, ref_cfg, frame_seed(frame.frame_id) + k)[0])
                   for k in range(1, seeds)]
    row = {"frame": name, "fitted": by_seed[0], "gt_plane": score(oracle), "seeds": by_seed,
           "reference_seeds": by_ref_seed,
           "plane_fitted": plane_summary(fitted[0][1]), "plane_gt": plane_summary(ref_fit)}
    if figure:
        reference = np.where(gt.valid, ref, IGNORE).astype(np.uint8)
        row["panels"] = figure_row(name, frame, reference, fitted[0][0], height_panel(fused.depth, frame.calib, ref_fit.plane))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint of the fused depth (default: shipped)")
    parser.add_argument("--seeds", type=int, default=7, help="RANSAC seeds to try per frame (the first is the pipeline's)")
    parser.add_argument("--figure", default=None, help="also draw the labels and heights of every frame into this PNG")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    backend = make_backend("fused", args.checkpoint, "cpu")
    print(f"{'frame':<20}{'fitted':>8}{'gt plane':>10}{'seeds min-max':>16}{'ref. seeds min':>16}   "
          "plane fitted / gt (height m, pitch, roll deg)")
    rows, panels = [], []
    for name in KITTI_FRAMES:
        r = score_frame(name, backend, args.seeds, figure=bool(args.figure))
        panels += r.pop("panels", [])
        rows.append(r)
        pf, pg = r["plane_fitted"], r["plane_gt"]
        print(f"{name:<20}{100 * r['fitted']:>8.1f}{100 * r['gt_plane']:>10.1f}"
              f"{100 * min(r['seeds']):>9.1f}-{100 * max(r['seeds']):.1f}"
              f"{100 * min(r['reference_seeds'], default=1.0):>16.1f}   "
              f"{pf['height_m']:.3f} {pf['pitch_deg']:+.2f} {pf['roll_deg']:+.2f} / "
              f"{pg['height_m']:.3f} {pg['pitch_deg']:+.2f} {pg['roll_deg']:+.2f}", flush=True)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("fitted", "gt_plane")}
    print(f"{'mean':<20}{100 * mean['fitted']:>8.1f}{100 * mean['gt_plane']:>10.1f}")
    report = {"checkpoint": backend.config()["stereonet"]["checkpoint"], "seeds": args.seeds, "rows": rows, "mean": mean}
    atomic_write_text(args.out, json.dumps(report, indent=1))
    if args.figure:
        save_png(args.figure, tile(panels, cols=4))
        print(f"wrote {args.figure}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
