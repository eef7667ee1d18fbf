"""How the frame confidence's `sharpness` term (stereonet.confidence) got its reference and weight, without real GT.

A blurred frame still matches everywhere, smoothly and wrongly: SGBM stays dense, the photometric
match is high, and the hole median of the fused backend (stereonet.fusion.hole_median) no longer
leaves the speckle that made noisy frames rank low, so blurred copies ranked with the untouched
frames.  `sharpness` = min(1, `sharpness_ratio` / sharpness_ref) reads the image's finest detail.
This script chooses `sharpness_ref` and the term's weight from a grid, every other weight held at
its default:

- on synthetic scenes with exact GT and their 8 degraded copies each (the rows of
  `bench_confidence.py --synthetic ... --out FILE`, passed as `--rows FILE`; their images are
  rebuilt from `--synthetic` to measure the ratio), the worst Spearman rank correlation with D1-all
  over the three backends (ties within 0.005: the best mean), as `bench_confidence.py --fit` ranks;
- on the 20 real KITTI odometry frames without GT (`--unlabelled`), the ratio of each untouched
  frame, printed: a reference above them would mark sharp camera frames down.

No real GT frame is read.

    python benchmarks/bench_confidence.py --cache runs/passes --synthetic runs/fusion-synth --out runs/conf-synth.json
    python benchmarks/fit_sharpness.py --rows runs/conf-synth.json

Prints the grid and writes benchmarks/out/sharpness.json (`--out`).
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from pipeline.base.io_utils import atomic_write_text
from pipeline.inputs.manifest import manifest_or_root
from stereonet.confidence import TERMS, ConfidenceConfig, sharpness_ratio

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_confidence import confidences, pick_robust, spearman  # noqa: E402
from degrade import degraded_copies  # noqa: E402
from real_frames import ODOMETRY_ROOT  # noqa: E402
from synth_frames import FUSION_SYNTH_ROOT  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "sharpness.json"
GRID = {"sharpness_ref": (0.3, 0.4, 0.5, 0.6), "weight": (0.0, 0.5, 1.0, 2.0)}


def ratios(root: Path, frames: int) -> pd.DataFrame:
    """(frame, copy, ratio) of each scene of `root` and its degraded copies (`benchmarks/degrade.py`)."""
    man = manifest_or_root(root)
    out = []
    for i in range(min(frames, len(man))):
        frame, name = man.load_frame(i), str(man.rows["frame_id"][i])
        for tag, copy in [("untouched", frame)] + degraded_copies(frame):
            out.append({"frame": name, "copy": tag, "ratio": sharpness_ratio(copy.left)})
    return pd.DataFrame(out)


def score(rows: pd.DataFrame, ref: float, weight: float) -> dict[str, float]:
    """{backend: Spearman of the confidence (default weights, `sharpness` at `weight` and `ref`) with -D1-all}."""
    weights = dict(zip(TERMS, ConfidenceConfig().weights), sharpness=weight)
    cfg = ConfidenceConfig(sharpness_ref=ref, weights=tuple(weights[t] for t in TERMS))
    rows = rows.assign(sharpness=np.minimum(1.0, rows["ratio"] / ref))
    return {b: -spearman(confidences(part, cfg), part["d1_all"].to_numpy())
            for b, part in rows.groupby("backend", sort=False)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rows", required=True, help="bench_confidence.py's JSON of a synthetic run")
    parser.add_argument("--synthetic", default=str(FUSION_SYNTH_ROOT), help="the synthetic root those rows came from")
    parser.add_argument("--frames", type=int, default=6, help="synthetic frames the rows cover")
    parser.add_argument("--unlabelled", default=str(ODOMETRY_ROOT / "dataset"),
                        help="real frames without GT, for their untouched ratios")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    rows = pd.DataFrame(json.loads(Path(args.rows).read_text())["rows"]).drop(columns=["sharpness"], errors="ignore")
    rows["frame"] = rows["frame"].astype(str)
    rows = rows.merge(ratios(Path(args.synthetic), args.frames), on=["frame", "copy"], validate="many_to_one")
    man = manifest_or_root(Path(args.unlabelled))
    odometry = [sharpness_ratio(man.load_frame(i).left) for i in range(min(20, len(man)))]
    print(f"untouched ratios, synthetic: {rows[rows['copy'] == 'untouched']['ratio'].min():.3f} to "
          f"{rows[rows['copy'] == 'untouched']['ratio'].max():.3f}; real odometry frames: {min(odometry):.3f} to "
          f"{max(odometry):.3f}")
    grid = []
    for ref, weight in itertools.product(GRID["sharpness_ref"], GRID["weight"]):
        rho = score(rows, ref, weight)
        grid.append({"sharpness_ref": ref, "weight": weight, **rho, "worst": min(rho.values()),
                     "mean": float(np.mean(list(rho.values())))})
    table = pd.DataFrame(grid)
    print(table.to_string(index=False, float_format=lambda v: f"{v:.3f}"))
    pick = table.iloc[pick_robust(table["worst"].to_numpy(), table["mean"].to_numpy())]
    print(f"\npick: sharpness_ref {pick['sharpness_ref']}, weight {pick['weight']} (worst {pick['worst']:.3f}, "
          f"mean {pick['mean']:.3f})")
    chosen = {k: float(pick[k]) for k in ("sharpness_ref", "weight")}
    atomic_write_text(args.out, json.dumps({"grid": grid, "pick": chosen, "odometry_untouched_ratio": odometry},
                                           indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
