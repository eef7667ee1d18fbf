"""Fit the fused backend's hole rule (stereonet.fusion) without the real GT frames.

In SGBM's holes the fused backend takes the network's disparity or SGBM's own row fill, by a
logistic model of GT-free evidence (`stereonet.fusion.fusion_features`).  This script fits that
model's coefficients on two sets, neither of which is a frame the depth is scored on:

- synthetic scenes (`qseg-pipeline synth`, exact GT; rendered here with --synth-seed if missing);
- the 20 unlabelled KITTI odometry pairs of ../shared/realdata: there a second SGBM with a wider
  window and a looser uniqueness test (block 11, uniqueness 5, as `calibrate_uncertainty.py`)
  matches, left-right consistently, part of the default SGBM's holes, and its value stands in for
  the truth (no GT needed; its own errors make the odometry targets noisier than the synthetic ones).

Samples are the hole pixels with a target where exactly one candidate is right in the D1 sense
(error <= 3 px or <= 5 %); the label is "the network is the right one".  Each set weighs the same in
the fit (an L2-regularised logistic regression by Newton steps).  It reports, per set and frame, the
share of those pixels each rule gets wrong (fill only, network only, the fitted rule), in-sample and
with the model fitted on the other set, and writes benchmarks/out/fusion.json with the coefficients
to put into `FusionConfig`.  Usage:

    python benchmarks/calibrate_fusion.py --checkpoint runs/stereonet-real/stereonet.pt
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import torch
from click.testing import CliRunner

from pipeline.cli import main as cli
from pipeline.depth.backends import StereoNetBackend
from pipeline.base.io_utils import atomic_write_text
from pipeline.inputs.manifest import manifest_or_root
from stereonet.fusion import FEATURES, FusionConfig, fusion_features
from stereonet.sgbm import SgbmConfig, lr_check, sgbm_both_views, sgbm_disparity

REPO = Path(__file__).resolve().parents[1]
ODOMETRY = REPO.parent / "shared" / "realdata" / "kitti-odometry00-ChenJiahao-SLAM-Demo"
OUT = Path(__file__).resolve().parent / "out" / "fusion.json"


def d1_good(value: np.ndarray, target: np.ndarray) -> np.ndarray:
    err = np.abs(value - target)
    return (err <= 3) | (err <= 0.05 * target)


def passes(net: StereoNetBackend, frame, cache: Path | None) -> dict[str, np.ndarray]:
    """SGBM's and the network's disparities of both views (the slow part), kept in `cache`/<frame_id>.npz
    (delete the folder after changing the checkpoint or the SGBM settings)."""
    path = cache / f"{frame.frame_id}.npz" if cache else None
    if path is not None and path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in ("d_l", "d_r", "net_l", "net_r")}
    d_l, d_r = sgbm_both_views(frame.left, frame.right, SgbmConfig())
    out = {"d_l": d_l, "d_r": d_r, "net_l": net.disparity(frame.left, frame.right),
           "net_r": net.right_disparity(frame.left, frame.right)}
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **out)
    return out


def frame_samples(net: StereoNetBackend, frame, target: np.ndarray, target_valid: np.ndarray,
                  cfg: FusionConfig, per_frame: int, rng: np.random.Generator,
                  cache: Path | None = None) -> dict[str, np.ndarray]:
    """Features and labels of one frame's decisive hole pixels (subsampled to `per_frame`)."""
    p = passes(net, frame, cache)
    raw, n_l, n_r = p["d_l"], p["net_l"], p["net_r"]
    trusted = lr_check(raw, p["d_r"], SgbmConfig().lr_tolerance)
    grey = [cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in (frame.left, frame.right)]
    feats, fill = fusion_features(grey[0], grey[1], np.where(trusted, raw, 0), trusted, raw, n_l, n_r, cfg)
    xs = np.arange(n_l.shape[1])[None, :]
    hole = ~trusted & (xs - n_l >= 0) & trusted.any(axis=1, keepdims=True) & target_valid
    good_n, good_f = d1_good(n_l, target), d1_good(fill, target)
    decisive = hole & (good_n != good_f)
    idx = np.flatnonzero(decisive)
    if len(idx) > per_frame:
        idx = rng.choice(idx, per_frame, replace=False)
    return {"x": feats.reshape(-1, len(FEATURES))[idx], "y": good_n.reshape(-1)[idx].astype(np.float64),
            "holes": int(hole.sum()), "decisive": int(decisive.sum()),
            "fill_bad": int((hole & ~good_f).sum()), "net_bad": int((hole & ~good_n).sum())}


def fit_logistic(x: np.ndarray, y: np.ndarray, w: np.ndarray, l2: float = 1e-3, steps: int = 30) -> np.ndarray:
    """Weighted L2-regularised logistic regression by Newton steps -> coefficients (len(FEATURES),)."""
    beta = np.zeros(x.shape[1])
    for _ in range(steps):
        p = 1 / (1 + np.exp(-np.clip(x @ beta, -30, 30)))
        grad = x.T @ (w * (p - y)) + l2 * beta
        hess = (x * (w * p * (1 - p))[:, None]).T @ x + l2 * np.eye(x.shape[1])
        step = np.linalg.solve(hess, grad)
        beta -= step
        if np.abs(step).max() < 1e-6:
            break
    return beta


def wrong_share(x: np.ndarray, y: np.ndarray, beta: np.ndarray, threshold: float) -> float:
    take = 1 / (1 + np.exp(-np.clip(x @ beta, -30, 30))) > threshold
    return float(np.mean(take != (y > 0.5))) if len(y) else float("nan")


def synthetic_frames(root: Path, frames: int, seed: int):
    if not root.exists():
        res = CliRunner().invoke(cli, ["synth", str(root), "--frames", str(frames), "--size", "1242x375",
                                       "--seed", str(seed), "--layout", "stereo2015"])
        if res.exit_code:
            raise SystemExit(f"synth failed: {res.output}")
    man = manifest_or_root(root)
    for i in range(min(frames, len(man))):
        frame = man.load_frame(i)
        yield frame, frame.gt_disparity, frame.gt_disparity > 0


def odometry_frames(root: Path, frames: int):
    check = SgbmConfig(block_size=11, uniqueness_ratio=5)
    man = manifest_or_root(root)
    for i in range(min(frames, len(man))):
        frame = man.load_frame(i)
        target, valid = sgbm_disparity(frame.left, frame.right, check)
        yield frame, target, valid


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", required=True)
    parser.add_argument("--synth-root", default=str(REPO / "runs/fusion-synth"))
    parser.add_argument("--synth-frames", type=int, default=12)
    parser.add_argument("--synth-seed", type=int, default=2020)
    parser.add_argument("--odometry", default=str(ODOMETRY))
    parser.add_argument("--odometry-frames", type=int, default=20, help="the first N odometry pairs")
    parser.add_argument("--per-frame", type=int, default=20000, help="decisive pixels sampled per frame")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", default=None, help="keep each frame's SGBM and network disparities here")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    net = StereoNetBackend(args.checkpoint, "cpu")
    cfg, rng = FusionConfig(), np.random.default_rng(0)
    sets = {"synthetic": synthetic_frames(Path(args.synth_root), args.synth_frames, args.synth_seed),
            "odometry": odometry_frames(Path(args.odometry), args.odometry_frames)}
    data: dict[str, list[dict]] = {}
    for name, frames in sets.items():
        data[name] = []
        for frame, target, valid in frames:
            s = frame_samples(net, frame, target, valid, cfg, args.per_frame, rng,
                              Path(args.cache) / name if args.cache else None)
            s["frame"] = frame.frame_id
            data[name].append(s)
            print(f"{name:<10} {frame.frame_id:<32} holes with a target {s['holes']:>7}  decisive {s['decisive']:>6}  "
                  f"fill wrong {s['fill_bad'] / max(1, s['holes']):.3f}  network wrong {s['net_bad'] / max(1, s['holes']):.3f}",
                  flush=True)
    pooled = {n: (np.concatenate([s["x"] for s in v]), np.concatenate([s["y"] for s in v])) for n, v in data.items()}
    weight = {n: np.full(len(y), 1.0 / max(1, len(y))) for n, (_, y) in pooled.items()}
    x = np.concatenate([pooled[n][0] for n in pooled])
    y = np.concatenate([pooled[n][1] for n in pooled])
    beta = fit_logistic(x, y, np.concatenate([weight[n] for n in pooled]))
    alone = {n: fit_logistic(*pooled[n], weight[n]) for n in pooled}
    report = {"features": list(FEATURES), "coefficients": beta.tolist(), "threshold": cfg.threshold,
              "per_set_coefficients": {n: b.tolist() for n, b in alone.items()}, "sets": {}}
    print("\nshare of decisive hole pixels decided wrongly (fill only / network only / fitted rule, "
          "both sets / fitted on the other set alone):")
    for n, (xs, ys) in pooled.items():
        other = alone[[m for m in pooled if m != n][0]]
        row = {"decisive": int(len(ys)), "fill_only": float(np.mean(ys > 0.5)), "network_only": float(np.mean(ys < 0.5)),
               "rule": wrong_share(xs, ys, beta, cfg.threshold), "rule_other_set": wrong_share(xs, ys, other, cfg.threshold),
               "frames": [{"frame": s["frame"], "fill_only": float(np.mean(s["y"] > 0.5)) if len(s["y"]) else None,
                           "rule": wrong_share(s["x"], s["y"], beta, cfg.threshold)} for s in data[n]]}
        report["sets"][n] = row
        print(f"  {n:<10} {row['decisive']:>7} px: {row['fill_only']:.3f} / {row['network_only']:.3f} / "
              f"{row['rule']:.3f} / {row['rule_other_set']:.3f}")
    print("\ncoefficients (FusionConfig.coefficients):")
    print("    " + ", ".join(f"{b:.3f}" for b in beta))
    for f, b in zip(FEATURES, beta):
        print(f"  {f:<12} {b:+.3f}")
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
