"""How the sgbm backend's `fill_consistency` term (stereonet.confidence) got its scale and weight, without real GT.

The sgbm backend has no network, so its frame confidence lacks the two network terms that make the
fused and stereonet ones rank frames by D1-all; its fill (SGBM's holes filled along each row) is
where its errors are, and `fill_consistency` reads how often that fill breaks off from the rows
above and below (`stereonet.confidence.fill_jump_share`).  This script chooses the term's
`fill_jump_max` and weight from a grid, holding every other weight at its default:

- on synthetic scenes with exact GT (`--synthetic`, default runs/fusion-synth: all 12 scenes) and
  their 8 degraded copies each (`benchmarks/degrade.py`), the sgbm confidence's Spearman rank
  correlation with D1-all (holes filled KITTI-style), and the threshold rule with a margin: every
  untouched frame at least `--margin` above labels' KITTI_MIN_CONFIDENCE, every copy over 40 % D1-all
  at least `--margin` below it;
- on real KITTI frames without GT (`--unlabelled`, default the 20 odometry frames of
  ../shared/realdata), where synthetic scenes may mislead (real scenes have far more depth edges):
  every frame at least `--margin` above the threshold, and each of `--copies-of` of them above its
  copy at the stronger level of each degradation (darker, noisier, more blurred, more over-exposed:
  a worse depth for any backend).

The pick: the best synthetic Spearman among the grid points that keep every rule.  No real GT frame
is read.  SGBM's passes are cached under `--cache` (`<cache>/synthetic|unlabelled/sgbm-only/`):
about 1 s per frame and copy on one core the first time (168 of them), seconds after.

    python benchmarks/fit_fill_consistency.py --cache runs/passes

Prints the grid and writes benchmarks/out/fill_consistency.json (`--out`).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from pipeline.base.io_utils import atomic_write_text
from pipeline.inputs.manifest import manifest_or_root
from pipeline.labelling.run import KITTI_MIN_CONFIDENCE
from stereonet.confidence import TERMS, ConfidenceConfig, fill_consistency, fill_jump_share, frame_confidence
from stereonet.evaluate import disparity_metrics
from stereonet.sgbm import SgbmConfig, lr_check

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_confidence import BAD_D1, spearman  # noqa: E402
from degrade import KINDS, degraded_copies  # noqa: E402
from real_frames import ODOMETRY_ROOT  # noqa: E402
from stereo_passes import from_passes, passes  # noqa: E402
from synth_frames import FUSION_SYNTH_ROOT  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "fill_consistency.json"
ODOMETRY = ODOMETRY_ROOT / "dataset"
GRID = {"fill_jump_max": (0.05, 0.1, 0.2), "weight": (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)}
STRONGER = {f"{kind}-{levels[-1]:g}" for kind, levels in KINDS.items()}  # each kind's worse level, as copies are tagged


def frame_row(name: str, tag: str, frame, cache: Path | None) -> dict:
    """One frame or copy: the sgbm backend's GT-free terms, its fill's jump share, and D1-all (NaN without GT)."""
    p = passes(None, frame, cache)
    disparity, confidence = from_passes("sgbm", frame, p)  # SGBM's trusted matches, row-filled
    trusted = lr_check(p["d_l"], p["d_r"], SgbmConfig().lr_tolerance)
    d1 = disparity_metrics(disparity, frame.gt_disparity)["d1_all"] if frame.gt_disparity is not None else np.nan
    return {"frame": name, "copy": tag, "d1_all": d1, "fill_jump_share": fill_jump_share(disparity, ~trusted),
            **confidence["terms"]}


def measure(root: Path, n: int, copies_of: set[int], cache: Path | None) -> pd.DataFrame:
    """Rows of the first `n` frames of `root`, with the 8 degraded copies of the frames in `copies_of`."""
    man = manifest_or_root(root)
    rows = []
    for i in range(min(n, len(man))):
        frame = man.load_frame(i)
        for tag, copy in [("untouched", frame)] + (degraded_copies(frame) if i in copies_of else []):
            rows.append(frame_row(frame.frame_id, tag, copy, cache))
            print(f"{root.name:<12} {rows[-1]['frame']:<28} {tag:<10} D1-all {100 * rows[-1]['d1_all']:5.1f} %  "
                  f"fill jumps {100 * rows[-1]['fill_jump_share']:.2f} %", flush=True)
    return pd.DataFrame(rows)


def confidences(rows: pd.DataFrame, fill_jump_max: float, weight: float) -> np.ndarray:
    """Each row's sgbm confidence with fill_consistency at this scale and weight (the other weights:
    defaults, but `sharpness` 0: it came after this choice, which the script reproduces)."""
    weights = dict(zip(TERMS, ConfidenceConfig().weights), fill_consistency=weight, sharpness=0.0)
    cfg = replace(ConfidenceConfig(), fill_jump_max=fill_jump_max, weights=tuple(weights[t] for t in TERMS))
    shared = [t for t in ("exposure", "texture", "sgbm_density", "photometric") if t in rows]
    return np.array([frame_confidence({**{t: r[t] for t in shared},
                                       "fill_consistency": fill_consistency(r["fill_jump_share"], fill_jump_max)}, cfg)
                     for _, r in rows.iterrows()])


def score(synthetic: pd.DataFrame, unlabelled: pd.DataFrame, fill_jump_max: float, weight: float,
          threshold: float, margin: float) -> dict:
    """The synthetic Spearman and the rules of the module docstring at one grid point."""
    conf, free = confidences(synthetic, fill_jump_max, weight), confidences(unlabelled, fill_jump_max, weight)
    untouched = (synthetic["copy"] == "untouched").to_numpy()
    bad = ~untouched & (synthetic["d1_all"].to_numpy() > BAD_D1)
    free_untouched = (unlabelled["copy"] == "untouched").to_numpy()
    own = dict(zip(unlabelled["frame"][free_untouched], free[free_untouched]))
    stronger = unlabelled["copy"].isin(STRONGER).to_numpy()
    below = [free[i] < own[unlabelled["frame"].iloc[i]] for i in np.flatnonzero(stronger)]
    out = {"fill_jump_max": fill_jump_max, "weight": weight,
           "spearman": -spearman(conf, synthetic["d1_all"].to_numpy()),
           "lowest_untouched": float(conf[untouched].min()),
           "highest_bad": float(conf[bad].max()) if bad.any() else None,
           "lowest_unlabelled": float(free[free_untouched].min()),
           "stronger_copies_below": f"{sum(below)}/{len(below)}"}
    bad_clear = not bad.any() or out["highest_bad"] <= threshold - margin
    out["kept"] = bool(out["lowest_untouched"] >= threshold + margin and bad_clear
                       and out["lowest_unlabelled"] >= threshold + margin and all(below))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--synthetic", default=str(FUSION_SYNTH_ROOT), help="synthetic root with exact GT")
    parser.add_argument("--frames", type=int, default=12, help="synthetic frames used (each with its 8 copies)")
    parser.add_argument("--unlabelled", default=str(ODOMETRY), help="real frames without GT")
    parser.add_argument("--copies-of", type=int, default=5,
                        help="unlabelled frames (every n / this-th) given degraded copies")
    parser.add_argument("--margin", type=float, default=0.03, help="how far the rules keep frames from the threshold")
    parser.add_argument("--cache", default=None, help="keep each frame's SGBM passes here")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    cv2.setNumThreads(args.threads)
    cache = Path(args.cache) if args.cache else None
    synthetic = measure(Path(args.synthetic), args.frames, set(range(args.frames)),
                        cache / "synthetic" if cache else None)
    n_free = len(manifest_or_root(args.unlabelled))
    # Every (n / copies_of)-th frame from the first: 0, 4, 8, 12, 16 of the 20 odometry frames, the
    # frames the choice was made on.  The rule is on the edge there: with 0, 5, 10, 14, 19 one over-5
    # copy scores 0.666 against its frame's 0.665 at weight 8, and the pick is weight 4.
    spaced = set(range(0, n_free, max(1, n_free // args.copies_of))) if args.copies_of else set()
    unlabelled = measure(Path(args.unlabelled), n_free, spaced, cache / "unlabelled" if cache else None)
    base = {"spearman": -spearman(confidences(synthetic, 0.1, 0.0), synthetic["d1_all"].to_numpy())}
    grid = [score(synthetic, unlabelled, s, w, KITTI_MIN_CONFIDENCE, args.margin)
            for s, w in itertools.product(GRID["fill_jump_max"], GRID["weight"])]
    kept = [g for g in grid if g["kept"]]
    pick = max(kept, key=lambda g: g["spearman"]) if kept else None
    print(f"\nsgbm on {len(synthetic)} synthetic frames and copies, without fill_consistency: "
          f"Spearman {base['spearman']:.3f}")
    print(f"{'fill_jump_max':>14}{'weight':>8}{'Spearman':>10}{'untouched':>11}{'>40%':>7}{'unlabelled':>12}"
          f"{'stronger':>10}  kept")
    for g in grid:
        print(f"{g['fill_jump_max']:>14g}{g['weight']:>8g}{g['spearman']:>10.3f}{g['lowest_untouched']:>11.3f}"
              f"{g['highest_bad'] or float('nan'):>7.3f}{g['lowest_unlabelled']:>12.3f}"
              f"{g['stronger_copies_below']:>10}  {g['kept']}")
    print(f"\npick: {pick}")
    report = {"threshold": KITTI_MIN_CONFIDENCE, "margin": args.margin, "without": base, "grid": grid, "pick": pick,
              "rows": {"synthetic": synthetic.to_dict("records"), "unlabelled": unlabelled.to_dict("records")}}
    atomic_write_text(args.out, json.dumps(report, indent=1, default=float))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
