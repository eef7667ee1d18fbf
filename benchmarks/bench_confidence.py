"""The per-frame depth confidence (stereonet.confidence) against the real D1-all, on frames and degraded copies.

For each frame (default: the five real KITTI frames with GT in ../shared/realdata; `--synthetic ROOT`:
synthetic scenes with exact GT instead) and its degraded copies (`benchmarks/degrade.py`: darkened,
noisy, blurred, over-exposed, two levels each, both views alike) it computes each backend asked for
(default: fused, sgbm, stereonet) from the frame's SGBM and network passes by the backends' own
functions (`stereo_passes.from_passes`; the passes cached under --cache by the checkpoint's hash),
scores its disparity against the GT (D1-all, holes filled KITTI-style) and records the frame
confidence terms the backend computes without GT.  It reports, per backend:

- Spearman's rank correlation between the confidence and D1-all, sign flipped (1: the confidence
  orders the frames exactly by how wrong their depth is; the target is >= 0.8);
- the threshold check: at the run's `--min-confidence` (default: labels' default) every untouched
  frame must be kept and every copy whose D1-all is over 40 % dropped;
- with `--fit`, the weights of the confidence's terms (a grid) that give the best worst-case
  Spearman over the backends, and the threshold halfway (geometric mean) between the lowest
  confidence of an untouched frame and the highest of a copy over 40 %: how the defaults of
  ConfidenceConfig.weights and labels' --min-confidence were chosen, on `--synthetic` frames.

Prints a table and writes benchmarks/out/confidence.json (`--out`).  Usage:

    python benchmarks/bench_confidence.py --cache runs/passes [--checkpoint CKPT]
    python benchmarks/bench_confidence.py --cache runs/passes [--checkpoint CKPT] --synthetic runs/fusion-synth --fit

The second is the refit of ConfidenceConfig.weights and labels' KITTI_MIN_CONFIDENCE for a new
checkpoint (6 synthetic scenes and their 48 copies; about 10 s of passes per frame on an idle core
the first time, under a minute from the cache); the first then checks them on the real frames.
"""

from __future__ import annotations

import argparse
import itertools
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import torch

from pipeline.depth.backends import StereoNetBackend
from pipeline.base.io_utils import atomic_write_text
from pipeline.labelling.run import KITTI_MIN_CONFIDENCE
from pipeline.inputs.manifest import manifest_or_root
from pipeline.depth.shipped import default_checkpoint
from stereonet.confidence import OPTIONAL_TERMS, ROW_FILL_TERMS, TERMS, ConfidenceConfig, frame_confidence
from stereonet.evaluate import disparity_metrics

sys.path.insert(0, str(Path(__file__).resolve().parent))
from degrade import KINDS, degraded_copies  # noqa: E402
from real_frames import load_real_frame, real_frame_names  # noqa: E402
from stereo_passes import from_passes, passes  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "confidence.json"
BAD_D1 = 0.40  # copies above this D1-all must be dropped


# Terms whose weight fit() holds: each has its own script, which chooses it with its scale.
HELD_TERMS = ROW_FILL_TERMS + ("sharpness",)


def pick_robust(worst: np.ndarray, mean: np.ndarray, tie: float = 0.005) -> int:
    """The index of the best candidate: the best worst case (worst (K,)), and among those within
    `tie` of it the best mean (mean (K,)); the first such on equal means."""
    return int(np.argmax(np.where(worst >= worst.max() - tie, mean, -np.inf)))


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    """Spearman's rank correlation (average ranks for ties)."""
    ra, rb = pd.Series(a).rank().to_numpy(), pd.Series(b).rank().to_numpy()
    return float(np.corrcoef(ra, rb)[0, 1])


def frames_of(args) -> list[tuple[str, object]]:
    if args.synthetic:
        man = manifest_or_root(args.synthetic)
        return [(man.rows["frame_id"][i], man.load_frame(i)) for i in range(min(args.frames, len(man)))]
    names = [n for n in real_frame_names(kitti_only=True) if not args.only or n in args.only]
    return [(name, load_real_frame(name)) for name in names]


def measure(net: StereoNetBackend, names: list[str], frames: list, cache: Path | None, kinds: list[str] | None = None,
            untouched: bool = True) -> list[dict]:
    """One row per frame or copy and backend: D1-all (holes filled KITTI-style) and the confidence the
    backend computes, recomputed from the frame's SGBM and network passes (`stereo_passes.from_passes`,
    the backends' own functions; the passes cached under `cache`)."""
    rows = []
    chosen = {k: v for k, v in KINDS.items() if kinds is None or k in kinds}
    # Every term of every backend, whatever the default weights (the stereonet backend computes
    # net_lr only when it is weighted); check() and fit() recompute the confidence from the terms.
    every_term = ConfidenceConfig(weights=(1.0,) * len(TERMS))
    for name, frame in frames:
        for tag, copy in [("untouched", frame)] * untouched + degraded_copies(frame, chosen):
            p = passes(net, copy, cache)
            for backend_name in names:
                disparity, confidence = from_passes(backend_name, copy, p, confidence=every_term)
                d1 = disparity_metrics(disparity, copy.gt_disparity)["d1_all"]
                rows.append({"frame": str(name), "copy": tag, "backend": backend_name, "d1_all": d1,
                             **confidence["terms"]})
                rows[-1]["confidence"] = confidences(pd.DataFrame([rows[-1]]), ConfidenceConfig())[0]
                print(f"{name:<28} {tag:<10} {backend_name:<9} D1-all {100 * d1:5.1f} %  confidence "
                      f"{rows[-1]['confidence']:.3f}  " + " ".join(f"{t} {rows[-1][t]:.3f}" for t in TERMS
                                                               if t in rows[-1]), flush=True)
    return rows


def confidences(part: pd.DataFrame, cfg: ConfidenceConfig) -> np.ndarray:
    """Each row's confidence recomputed from its terms by cfg (a term a backend lacks, OPTIONAL_TERMS: NaN, left out)."""
    records = part[[t for t in TERMS if t in part]].to_dict("records")
    return np.array([frame_confidence({k: v for k, v in r.items() if not (k in OPTIONAL_TERMS and pd.isna(v))}, cfg)
                     for r in records])


def check(rows: pd.DataFrame, cfg: ConfidenceConfig, threshold: float) -> dict:
    """Spearman and the threshold outcome per backend, with confidences recomputed from the terms by cfg."""
    out = {}
    for backend, part in rows.groupby("backend", sort=False):
        conf = confidences(part, cfg)
        untouched = (part["copy"] == "untouched").to_numpy()
        bad = (~untouched) & (part["d1_all"].to_numpy() > BAD_D1)
        out[backend] = {
            "frames": int(len(part)), "spearman": -spearman(conf, part["d1_all"].to_numpy()),
            "untouched_kept": int((conf[untouched] >= threshold).sum()), "untouched": int(untouched.sum()),
            "bad_dropped": int((conf[bad] < threshold).sum()), "bad": int(bad.sum()),
            "other_dropped": int((conf[~untouched & ~bad] < threshold).sum()),
            "lowest_untouched": float(conf[untouched].min()), "highest_bad": float(conf[bad].max()) if bad.any() else None,
        }
        out[backend]["passed"] = bool(out[backend]["spearman"] >= 0.8 and out[backend]["untouched_kept"] == untouched.sum()
                                      and out[backend]["bad_dropped"] == bad.sum())
    return out


def fit(rows: pd.DataFrame, base: ConfidenceConfig) -> tuple[ConfidenceConfig, float]:
    """The grid weights (0, 0.5, 1, 2 per term of TERMS) with the best worst-case Spearman over the
    backends, and their threshold.  The HELD_TERMS keep base's weights: the ROW_FILL_TERMS (the sgbm
    backend's alone) are chosen for sgbm by benchmarks/fit_fill_consistency.py, `sharpness` (with
    its reference) by benchmarks/fit_sharpness.py."""
    grid = [0.0, 0.5, 1.0, 2.0]
    fixed = dict(zip(TERMS, base.weights))
    axes = [[fixed[t]] if t in HELD_TERMS else grid for t in TERMS]
    combos = np.array([w for w in itertools.product(*axes) if any(w)])
    worst, mean_rho = np.full(len(combos), np.inf), np.zeros(len(combos))
    for _, part in rows.groupby("backend", sort=False):
        terms = part[[t for t in TERMS if t in part]].reindex(columns=list(TERMS)).to_numpy(np.float64)
        have = np.isfinite(terms) | ~np.isin(TERMS, OPTIONAL_TERMS)[None, :]
        logs = np.log(np.clip(np.nan_to_num(terms, nan=1.0), 1e-9, 1.0)) * have
        used = have.astype(np.float64) @ combos.T  # (rows, combos): the weight each row's mean uses
        score = np.where(used > 0, (logs @ combos.T) / np.maximum(used, 1e-12), -np.inf)
        ranks = pd.DataFrame(score).rank().to_numpy()
        d1 = pd.Series(part["d1_all"].to_numpy()).rank().to_numpy()
        r = ranks - ranks.mean(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):  # a combo ranking every frame alike: NaN, worst
            rho = -(r * (d1 - d1.mean())[:, None]).sum(axis=0) / np.sqrt((r ** 2).sum(axis=0) * ((d1 - d1.mean()) ** 2).sum())
        worst = np.minimum(worst, np.nan_to_num(rho, nan=-1.0))
        mean_rho += np.nan_to_num(rho, nan=-1.0)
    # The worst case over the backends first (sgbm, without the network terms, often sets it), then
    # the mean over them among the combos within 0.005 of the best worst case.
    best = combos[pick_robust(worst, mean_rho / len(rows["backend"].unique()))]
    cfg = ConfidenceConfig(**{**base.to_dict(), "weights": tuple(float(w) for w in best)})
    res = check(rows, cfg, 0.0)
    lows = [r["lowest_untouched"] for r in res.values()]
    highs = [r["highest_bad"] for r in res.values() if r["highest_bad"] is not None]
    threshold = float(np.sqrt(min(lows) * max(highs))) if highs and max(highs) > 0 else min(lows) / 2
    return cfg, round(threshold, 2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint (default: the shipped one)")
    parser.add_argument("--backend", action="append", default=None, help="sgbm, stereonet, fused (repeatable; default: all three)")
    parser.add_argument("--synthetic", default=None, help="a synthetic root instead of the real GT frames")
    parser.add_argument("--frames", type=int, default=6, help="synthetic frames used")
    parser.add_argument("--min-confidence", type=float, default=KITTI_MIN_CONFIDENCE)
    parser.add_argument("--fit", action="store_true", help="choose the term weights and the threshold on these frames")
    parser.add_argument("--kinds", default=None, help="only these degradations, comma-separated (to split a run)")
    parser.add_argument("--no-untouched", action="store_true", help="only the degraded copies (to split a run)")
    parser.add_argument("--only", action="append", default=None, help="only this real frame (repeatable; to split a run)")
    parser.add_argument("--rows", action="append", default=None,
                        help="reuse the rows of earlier runs' JSON (repeatable: their rows are joined; no backend runs)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", default=None, help="keep each frame's SGBM and network passes here (by checkpoint hash)")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    names = args.backend or ["fused", "sgbm", "stereonet"]
    if args.rows:
        rows = pd.DataFrame([r for path in args.rows for r in json.loads(Path(path).read_text())["rows"]])
    else:
        net = StereoNetBackend(default_checkpoint(args.checkpoint), "cpu")
        kinds = args.kinds.split(",") if args.kinds else None
        cache = Path(args.cache) / ("synthetic" if args.synthetic else "real") if args.cache else None
        rows = pd.DataFrame(measure(net, names, frames_of(args), cache, kinds, not args.no_untouched))
    cfg, threshold = ConfidenceConfig(), args.min_confidence
    report: dict = {"set": args.synthetic or "real KITTI GT frames", "rows": rows.to_dict("records")}
    if args.fit:
        cfg, threshold = fit(rows, cfg)
        report["fitted"] = {"weights": dict(zip(TERMS, cfg.weights)), "min_confidence": threshold}
        print(f"\nfitted weights {dict(zip(TERMS, cfg.weights))}, threshold {threshold}")
    report["config"], report["min_confidence"] = cfg.to_dict(), threshold
    report["check"] = check(rows, cfg, threshold)
    print(f"\nat min_confidence {threshold} (copies over {100 * BAD_D1:.0f} % D1-all must be dropped, untouched frames kept):")
    print(f"{'backend':<10}{'frames':>7}{'Spearman':>10}{'untouched kept':>16}{'>40% dropped':>14}{'others dropped':>16}  passed")
    for backend, r in report["check"].items():
        print(f"{backend:<10}{r['frames']:>7}{r['spearman']:>10.3f}{r['untouched_kept']:>10}/{r['untouched']:<5}"
              f"{r['bad_dropped']:>8}/{r['bad']:<5}{r['other_dropped']:>16}  {r['passed']}")
    atomic_write_text(args.out, json.dumps(report, indent=1, default=float))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
