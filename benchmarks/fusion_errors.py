"""Where the fused backend's D1 errors lie: SGBM's trusted pixels, the holes, the image border; and the hole headroom.

The fused disparity (stereonet.fusion) has four kinds of pixels, each with its own way of going
wrong, so a change aimed at one of them is judged by that one's share:

- `trusted`: SGBM's left-right consistent matches, kept as they are;
- `hole_network` / `hole_fill` / `hole_unchecked`: SGBM's holes where the network answered
  (x - d >= 0), which took the network's disparity or SGBM's row fill (`FusionConfig`'s logistic
  hole rule), or one of SGBM's unchecked matches that replaced the pick (`prefer_unchecked`);
- `border`: holes left of the right image (the network's x - d < 0), where `FusionConfig.border`
  decides; `rest`: rows without a trusted pixel.

A pixel's region is named by what it held before the hole median settled the map (`hole_median`);
whether it is wrong, by the final map.  `median_fixed` and `median_broke` count the target pixels
the median turned from wrong to right and from right to wrong.

Each share is the region's wrong pixels (D1: error > 3 px and > 5 %) over all pixels with a target,
so the shares add up to the frame's D1-all.  `hole_oracle` is what a perfect per-pixel pick between
the two hole candidates would leave wrong in the answered holes (both candidates wrong): the
headroom of the hole rule is hole_network + hole_fill - hole_oracle.  It prints one row per frame
for the synthetic scenes (exact GT), the 20 odometry pairs (target: the wider SGBM of
calibrate_fusion.py, which has no target in true occlusions) and the real GT frames (scoring only:
nothing here picks a parameter).  Reads the passes calibrate_fusion.py and bench_fusion.py cache.

    python benchmarks/fusion_errors.py --cache runs/passes [--sets synthetic,odometry,real]
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.depth.backends import StereoNetBackend
from pipeline.depth.shipped import default_checkpoint
from stereonet.fusion import FusionConfig, fused_disparity, hole_runs, network_answered
from stereonet.sgbm import SgbmConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibrate_fusion import d1_good, odometry_frames, synthetic_frames  # noqa: E402
from real_frames import ODOMETRY_ROOT, load_real_frame, real_frame_names  # noqa: E402
from stereo_passes import passes  # noqa: E402
from synth_frames import FUSION_SYNTH_ROOT  # noqa: E402

REGIONS = ("trusted", "hole_network", "hole_fill", "hole_unchecked", "border", "rest")


def error_breakdown(fused: np.ndarray, pick: np.ndarray, trusted: np.ndarray, took: np.ndarray, net: np.ndarray,
                    fill: np.ndarray, target: np.ndarray, target_valid: np.ndarray) -> dict[str, float]:
    """{region: share of the target pixels that lie in it and are wrong} for REGIONS, plus "d1_all"
    (their sum), "hole_oracle" (answered hole pixels where both the network and the fill are wrong),
    "median_fixed" and "median_broke" (pixels wrong in `pick` and right in `fused`, and the reverse).

    fused: (H, W) float px, the fused map; pick: (H, W) float px, the same before the hole median
    (which names each pixel's region); trusted: (H, W) bool SGBM's trusted pixels; took: (H, W)
    bool the hole pixels that took the network; net: (H, W) float px the network's raw disparity;
    fill: (H, W) float px SGBM's row fill (`hole_runs`; a hole pixel that took neither it nor the
    network took an unchecked match); target, target_valid: (H, W) the truth.
    """
    n = max(1, int(target_valid.sum()))
    bad = ~d1_good(fused, target) & target_valid
    bad_pick = ~d1_good(pick, target) & target_valid
    answered = network_answered(net)
    has_fill = trusted.any(axis=1, keepdims=True)
    hole = ~trusted & answered & has_fill
    kept_fill = hole & ~took & (pick == fill)
    regions = {"trusted": trusted, "hole_network": hole & took, "hole_fill": kept_fill,
               "hole_unchecked": hole & ~took & ~kept_fill, "border": ~trusted & ~answered & has_fill}
    regions["rest"] = ~(regions["trusted"] | hole | regions["border"])
    out = {name: float((bad & mask).sum()) / n for name, mask in regions.items()}
    out["d1_all"] = float(bad.sum()) / n
    both_wrong = hole & target_valid & ~d1_good(net, target) & ~d1_good(fill, target)
    out["hole_oracle"] = float(both_wrong.sum()) / n
    out["median_fixed"] = float((bad_pick & ~bad).sum()) / n
    out["median_broke"] = float((~bad_pick & bad).sum()) / n
    return out


def frame_breakdown(p: dict[str, np.ndarray], frame, target: np.ndarray, target_valid: np.ndarray,
                    cfg: FusionConfig) -> dict[str, float]:
    """error_breakdown of one frame from its passes (benchmarks/stereo_passes.py), as the fused backend fuses it."""
    grey = [cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in (frame.left, frame.right)]
    args = (grey[0], grey[1], p["d_l"], p["d_r"], p["net_l"], p["net_r"], SgbmConfig().lr_tolerance)
    fused, trusted, took = fused_disparity(*args, cfg)
    pick, _, _ = fused_disparity(*args, replace(cfg, hole_median_passes=0))
    fill = hole_runs(np.where(trusted, p["d_l"], 0).astype(np.float32), trusted)["fill"]
    return error_breakdown(fused, pick, trusted, took, p["net_l"], fill, target, target_valid)


def real_gt_frames():
    for name in real_frame_names():
        frame = load_real_frame(name)
        yield name, frame, frame.gt_disparity, frame.gt_disparity > 0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint (default: the shipped one)")
    parser.add_argument("--cache", default=None, help="the passes cache of bench_fusion.py / calibrate_fusion.py")
    parser.add_argument("--sets", default="synthetic,odometry,real")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    net = StereoNetBackend(default_checkpoint(args.checkpoint), "cpu")
    cache = Path(args.cache) if args.cache else None
    sources = {"synthetic": lambda: ((f.frame_id, f, t, v) for f, t, v in synthetic_frames(FUSION_SYNTH_ROOT, 12, 2020)),
               "odometry": lambda: ((f.frame_id, f, t, v) for f, t, v in odometry_frames(ODOMETRY_ROOT, 20, cache)),
               "real": real_gt_frames}
    cols = ("d1_all",) + REGIONS + ("hole_oracle", "median_fixed", "median_broke")
    for name in args.sets.split(","):
        if name not in sources:
            raise SystemExit(f"unknown set {name!r}; choose from {', '.join(sources)}")
        print(f"\n{name} (% of the pixels with a target)\n{'frame':<28}" + "".join(f"{c:>15}" for c in cols))
        rows = []
        for frame_id, frame, target, valid in sources[name]():
            p = passes(net, frame, cache / name if cache else None)
            rows.append(frame_breakdown(p, frame, target, valid, FusionConfig()))
            print(f"{frame_id[:27]:<28}" + "".join(f"{100 * rows[-1][c]:>15.2f}" for c in cols), flush=True)
        print(f"{'mean':<28}" + "".join(f"{100 * np.mean([r[c] for r in rows]):>15.2f}" for c in cols))


if __name__ == "__main__":
    main()
