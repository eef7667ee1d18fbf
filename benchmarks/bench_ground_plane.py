"""The road surface against a plane on each real GT frame: how much of the labels is the road model's.

Since issue 30 the labels' road is a surface (`labels.road`: a longitudinal profile, roll and camber,
fitted deterministically by `labels.road_fit.fit_road`), no longer one RANSAC plane.  This scores, per
KITTI GT frame, the fused labels (shipped network, not adapted) against the labels of the GT depth (with
their own surface), as pixel mIoU over the GT pixels both label, with three roads:

- `fitted surface`: the surface fitted to the fused depth, what `labels --depth fused` does;
- `GT surface`: the surface fitted to the GT depth (an oracle: the road fit's share of the gap);
- `GT plane`: the least-squares plane of the GT surface (`RoadSurface.plane`) used as the road: what a
  plane that fits the GT road as well as a plane can would give;

and the reference itself with its plane instead of its surface (`reference, plane`), against itself: how
much the non-planar part of the road moves the reference labels.  Per frame also each road's camera
height, pitch and roll (of its least-squares plane), and how far the GT surface leaves its own plane
within the fitted span (the largest |difference|, cm).  `--figure PNG` draws, per frame, the left image,
the GT depth's labels, the fused labels, and the fused depth's height above the GT depth's surface.
Pixels, not painted quadtree leaves: this isolates the road and is not the leaf mIoU of
`bench_default_labels.py`.  The GT only scores.

    python benchmarks/bench_ground_plane.py [--checkpoint CKPT] [--figure PNG] [--out benchmarks/out/ground_plane.json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import cv2
import numpy as np

from labels.calibration import Calibration
from labels.classes import IGNORE
from labels.config import LabelConfig
from labels.metrics import confusion_matrix, mean_iou
from labels.road import PLANE, SOURCE_NAMES, RoadSurface, surface_from_plane
from labels.segment import segment, segment_depth
from pipeline.base.draw import colourise, save_png, tile, titled
from pipeline.base.io_utils import atomic_write_text
from pipeline.depth.backends import depth_from_disparity, make_backend
from pipeline.depth.registry import BACKEND_SPECS

sys.path.insert(0, str(Path(__file__).resolve().parent))
from labels_digest import labels_digest  # noqa: E402
from real_frames import KITTI_FRAMES, load_real_frame  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "ground_plane.json"
COLUMNS = ("fitted surface", "GT surface", "GT plane", "reference, plane")


def road_summary(road: RoadSurface) -> dict:
    """Camera height [m] (to the least-squares plane), pitch and roll [deg] of a road, and its source."""
    nx, ny, nz, d = road.plane
    return {"height_m": round(float(-d), 4), "pitch_deg": round(math.degrees(math.atan2(nz, ny)), 3),
            "roll_deg": round(math.degrees(math.atan2(nx, ny)), 3), "source": SOURCE_NAMES[road.source]}


def plane_road(road: RoadSurface, config: LabelConfig) -> RoadSurface:
    """The road's least-squares plane (n, d) written as a road: Y = -(d + n_x X + n_z Z) / n_y."""
    nx, ny, nz, d = road.plane
    return surface_from_plane(config, -d / ny, -nz / ny, -nx / ny, PLANE, road.inliers)


def off_plane_cm(road: RoadSurface) -> float:
    """The largest |road - its least-squares plane| [cm] over +-camber_width and the knots' depths."""
    x, z = np.meshgrid(np.linspace(-road.camber_width, road.camber_width, 21),
                       np.linspace(road.knots[0], road.knots[-1], 41))
    nx, ny, nz, d = road.plane
    return float(np.max(np.abs(road.road_y(x, z) + (d + nx * x + nz * z) / ny)) * 100)


PANEL = (440, 134)  # W, H of each figure panel (the frames differ in size by a few pixels)
HEIGHT_RANGE = 0.2  # the height panel's colours span +-20 cm around the GT depth's road


def height_panel(depth: np.ndarray, calib: Calibration, road: RoadSurface) -> np.ndarray:
    """(H, W, 3) RGB: each finite depth pixel's height above `road` (blue below, green on it, red
    HEIGHT_RANGE or more above; a kerb 10 to 15 cm high shows yellow to orange), black elsewhere."""
    finite = np.isfinite(depth)
    above = -road.signed_height(np.where(finite, depth, 0.0).astype(np.float64), calib)
    grey = np.clip((above / HEIGHT_RANGE + 1) * 127.5, 0, 255).astype(np.uint8)
    rgb = cv2.cvtColor(cv2.applyColorMap(grey, cv2.COLORMAP_JET), cv2.COLOR_BGR2RGB)
    rgb[~finite] = 0
    return rgb


def figure_row(name: str, frame, ref: np.ndarray, label: np.ndarray, height: np.ndarray) -> list[np.ndarray]:
    def panel(rgb: np.ndarray, title: str) -> np.ndarray:
        return titled(cv2.resize(rgb, PANEL, interpolation=cv2.INTER_NEAREST), title)
    return [panel(frame.left, name), panel(colourise(ref), "GT depth's labels (the reference)"),
            panel(colourise(label), "fused labels, own road"),
            panel(height, f"fused height above the reference road, +-{HEIGHT_RANGE * 100:.0f} cm")]


def score_frame(name: str, backend, figure: bool = False) -> dict:
    frame = load_real_frame(name)
    fused = backend(frame)
    gt = depth_from_disparity(frame.gt_disparity, frame.gt_disparity > 0, frame.calib.fx, frame.calib.baseline)
    ref_cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["gt"].disparity_tolerance)
    ref, ref_road = segment_depth(gt.depth, gt.valid, frame.calib, ref_cfg)
    cfg = LabelConfig(disparity_tolerance=BACKEND_SPECS["fused"].disparity_tolerance)

    def score(label: np.ndarray) -> float:
        """Pixel mIoU against the GT labels, over the GT pixels both label."""
        return mean_iou(confusion_matrix(label, np.where(gt.valid & (label != IGNORE), ref, IGNORE)))

    fitted, fused_road = segment_depth(fused.depth, fused.valid, frame.calib, cfg, fused.uncertainty)
    gt_plane = plane_road(ref_road, cfg)
    scores = {"fitted surface": score(fitted),
              "GT surface": score(segment(fused.depth, fused.valid, frame.calib, ref_road, cfg, fused.uncertainty)),
              "GT plane": score(segment(fused.depth, fused.valid, frame.calib, gt_plane, cfg, fused.uncertainty)),
              "reference, plane": score(segment(gt.depth, gt.valid, frame.calib, plane_road(ref_road, ref_cfg), ref_cfg))}
    row = {"frame": name, "miou": scores, "road_fitted": road_summary(fused_road), "road_gt": road_summary(ref_road),
           "gt_off_plane_cm": round(off_plane_cm(ref_road), 2), "fitted_off_plane_cm": round(off_plane_cm(fused_road), 2)}
    if figure:
        reference = np.where(gt.valid, ref, IGNORE).astype(np.uint8)
        row["panels"] = figure_row(name, frame, reference, fitted, height_panel(fused.depth, frame.calib, ref_road))
    return row


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint of the fused depth (default: shipped)")
    parser.add_argument("--figure", default=None, help="also draw the labels and heights of every frame into this PNG")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    code = labels_digest()  # before the run: the code it imports
    print(f"labels code {code['all']} (benchmarks/labels_digest.py)", flush=True)
    backend = make_backend("fused", args.checkpoint, "cpu")
    print("| frame | " + " | ".join(COLUMNS) + " | camera height fitted / GT (m) | pitch fitted / GT (deg) | "
          "roll fitted / GT (deg) | GT surface off its plane (cm) |")
    print("|---|" + "---|" * (len(COLUMNS) + 4))
    rows, panels = [], []
    for name in KITTI_FRAMES:
        r = score_frame(name, backend, figure=bool(args.figure))
        panels += r.pop("panels", [])
        rows.append(r)
        pf, pg = r["road_fitted"], r["road_gt"]
        print(f"| {name} | " + " | ".join(f"{100 * r['miou'][c]:.1f}" for c in COLUMNS)
              + f" | {pf['height_m']:.3f} / {pg['height_m']:.3f} | {pf['pitch_deg']:+.2f} / {pg['pitch_deg']:+.2f} | "
              f"{pf['roll_deg']:+.2f} / {pg['roll_deg']:+.2f} | {r['gt_off_plane_cm']:.1f} |", flush=True)
    mean = {c: float(np.mean([r["miou"][c] for r in rows])) for c in COLUMNS}
    print("| mean | " + " | ".join(f"{100 * mean[c]:.1f}" for c in COLUMNS) + " | | | | |")
    report = {"checkpoint": backend.config()["stereonet"]["checkpoint"], "labels_code": code, "rows": rows,
              "mean": mean}
    atomic_write_text(args.out, json.dumps(report, indent=1))
    if args.figure:
        save_png(args.figure, tile(panels, cols=4))
        print(f"wrote {args.figure}")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
