"""Fit the fused backend's hole rule (stereonet.fusion) for a checkpoint, without the real GT frames.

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
the fit (an L2-regularised logistic regression by Newton steps).  It reports, per set, the share of
those pixels each rule gets wrong (fill only, network only, the fitted rule; in-sample and with the
model fitted on the other set alone) and the D1-all over the hole pixels with a target of the
fused map each rule gives, and writes benchmarks/out/fusion.json with the coefficients to put into
`FusionConfig.coefficients` (printed as a Python tuple and as a `[fusion]` config line).  It also
scores the coefficients in use (FusionConfig's defaults) on the same pixels and recommends replacing
them only when the refit's hole D1-all is lower on both sets (a GT-free rule; then check the real
GT frames with `benchmarks/bench_fusion.py --fit benchmarks/out/fusion.json`, scoring only).
The fit and its hole scores are the network-or-fill pick alone: SGBM's unchecked matches, which
replace the pick afterwards where they match the images better (`FusionConfig.unchecked_margin`),
are not part of them (bench_fusion.py scores the whole fused map).

The refit for a new checkpoint is this one command (CPU, one thread; the passes of each frame are
cached under --cache by the checkpoint's hash, so a rerun of the same checkpoint takes about a
minute):

    python benchmarks/calibrate_fusion.py --checkpoint NEW.pt --cache runs/passes

(default checkpoint: the shipped one, pipeline/weights/stereonet-kitti.pt).  On this 2-core CPU,
shared with a training run, the first run of a checkpoint takes about 10 s of network and SGBM per
frame on an idle core (32 frames: about 6 minutes; three to four times that under load), the fit
itself a few seconds.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.depth.backends import StereoNetBackend
from pipeline.base.io_utils import atomic_write_text
from pipeline.inputs.manifest import manifest_or_root
from pipeline.depth.shipped import default_checkpoint
from stereonet.fusion import FEATURES, FusionConfig, fusion_features, network_probability
from stereonet.sgbm import SgbmConfig, lr_check, sgbm_disparity

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import ODOMETRY_ROOT  # noqa: E402
from stereo_passes import network_answer, passes  # noqa: E402
from synth_frames import FUSION_SYNTH_ROOT, synthetic_manifest  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "fusion.json"


def d1_good(value: np.ndarray, target: np.ndarray) -> np.ndarray:
    err = np.abs(value - target)
    return (err <= 3) | (err <= 0.05 * target)


def frame_samples(p: dict[str, np.ndarray], frame, target: np.ndarray, target_valid: np.ndarray,
                  cfg: FusionConfig, per_frame: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Features and labels of one frame's decisive hole pixels (subsampled to `per_frame`), and the
    features and D1 outcomes of every hole pixel with a target (to score whole rules)."""
    raw, n_l, n_r = p["d_l"], network_answer(p["net_l"]), p["net_r"]  # n_l as the fused backend reads it
    trusted = lr_check(raw, p["d_r"], SgbmConfig().lr_tolerance)
    grey = [cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in (frame.left, frame.right)]
    feats, fill = fusion_features(grey[0], grey[1], np.where(trusted, raw, 0), trusted, raw, n_l, n_r, cfg)
    hole = ~trusted & (n_l > 0) & trusted.any(axis=1, keepdims=True) & target_valid
    good_n, good_f = d1_good(n_l, target), d1_good(fill, target)
    decisive = hole & (good_n != good_f)
    idx = np.flatnonzero(decisive)
    if len(idx) > per_frame:
        idx = rng.choice(idx, per_frame, replace=False)
    return {"x": feats.reshape(-1, len(FEATURES))[idx], "y": good_n.reshape(-1)[idx].astype(np.float64),
            "hole_x": feats[hole], "hole_good_n": good_n[hole], "hole_good_f": good_f[hole],
            "holes": int(hole.sum()), "decisive": int(decisive.sum()),
            "fill_bad": int((hole & ~good_f).sum()), "net_bad": int((hole & ~good_n).sum())}


def fit_logistic(x: np.ndarray, y: np.ndarray, w: np.ndarray, l2: float = 1e-3, steps: int = 30) -> np.ndarray:
    """Weighted L2-regularised logistic regression by Newton steps -> coefficients (x.shape[1],)."""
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


def hole_d1(samples: list[dict], beta: np.ndarray | None, threshold: float) -> float:
    """D1-all over the pooled hole pixels with a target of the map the rule gives (beta None: the
    fill everywhere; a beta of all +inf-like bias: the network everywhere)."""
    bad = total = 0
    for s in samples:
        if beta is None:
            good = s["hole_good_f"]
        else:
            take = network_probability(s["hole_x"], FusionConfig(coefficients=tuple(beta))) > threshold
            good = np.where(take, s["hole_good_n"], s["hole_good_f"])
        bad += int((~good).sum())
        total += len(good)
    return bad / max(1, total)


def synthetic_frames(root: Path, frames: int, seed: int):
    man = synthetic_manifest(root, frames, "1242x375", seed, "stereo2015")
    for i in range(min(frames, len(man))):
        frame = man.load_frame(i)
        yield frame, frame.gt_disparity, frame.gt_disparity > 0


def odometry_frames(root: Path, frames: int, cache: Path | None):
    check = SgbmConfig(block_size=11, uniqueness_ratio=5)
    man = manifest_or_root(root)
    for i in range(min(frames, len(man))):
        frame = man.load_frame(i)
        path = cache / "odometry-target" / f"{frame.frame_id}.npz" if cache else None
        if path is not None and path.is_file():
            with np.load(path) as z:
                target, valid = z["target"], z["valid"]
        else:
            target, valid = sgbm_disparity(frame.left, frame.right, check)
            if path is not None:
                path.parent.mkdir(parents=True, exist_ok=True)
                np.savez(path, target=target, valid=valid)
        yield frame, target, valid


def collect(net, args, cfg: FusionConfig) -> dict[str, list[dict]]:
    cache = Path(args.cache) if args.cache else None
    rng = np.random.default_rng(0)
    sets = {"synthetic": synthetic_frames(Path(args.synth_root), args.synth_frames, args.synth_seed),
            "odometry": odometry_frames(Path(args.odometry), args.odometry_frames, cache)}
    data: dict[str, list[dict]] = {}
    for name, frames in sets.items():
        data[name] = []
        for frame, target, valid in frames:
            p = passes(net, frame, cache / name if cache else None)
            s = frame_samples(p, frame, target, valid, cfg, args.per_frame, rng)
            s["frame"] = frame.frame_id
            data[name].append(s)
            print(f"{name:<10} {frame.frame_id:<32} holes with a target {s['holes']:>7}  decisive {s['decisive']:>6}  "
                  f"fill wrong {s['fill_bad'] / max(1, s['holes']):.3f}  network wrong {s['net_bad'] / max(1, s['holes']):.3f}",
                  flush=True)
    return data


def fit_sets(data: dict[str, list[dict]], columns: list[int]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """(coefficients fitted on both sets, {set: coefficients fitted on it alone}), zero outside `columns`."""
    pooled = {n: (np.concatenate([s["x"] for s in v])[:, columns], np.concatenate([s["y"] for s in v]))
              for n, v in data.items()}
    weight = {n: np.full(len(y), 1.0 / max(1, len(y))) for n, (_, y) in pooled.items()}

    def full(b: np.ndarray) -> np.ndarray:
        out = np.zeros(len(FEATURES))
        out[columns] = b
        return out

    both = fit_logistic(np.concatenate([pooled[n][0] for n in pooled]), np.concatenate([pooled[n][1] for n in pooled]),
                        np.concatenate([weight[n] for n in pooled]))
    return full(both), {n: full(fit_logistic(*pooled[n], weight[n])) for n in pooled}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint (default: the shipped one)")
    parser.add_argument("--synth-root", default=str(FUSION_SYNTH_ROOT))
    parser.add_argument("--synth-frames", type=int, default=12)
    parser.add_argument("--synth-seed", type=int, default=2020)
    parser.add_argument("--odometry", default=str(ODOMETRY_ROOT))
    parser.add_argument("--odometry-frames", type=int, default=20, help="the first N odometry pairs")
    parser.add_argument("--per-frame", type=int, default=20000, help="decisive pixels sampled per frame")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--cache", default=None, help="keep each frame's SGBM and network passes here (by checkpoint hash)")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    t0 = time.perf_counter()
    net = StereoNetBackend(default_checkpoint(args.checkpoint), "cpu")
    cfg = FusionConfig()
    data = collect(net, args, cfg)
    # The feature sets compared (the set is picked by the odometry and synthetic scores, never the GT frames).
    sets = {"all": list(range(len(FEATURES))), "first14": list(range(14))}
    report: dict = {"checkpoint": str(net.checkpoint), "checkpoint_sha256": net.config()["checkpoint_sha256"],
                    "features": list(FEATURES), "threshold": cfg.threshold, "feature_sets": {}}
    for fs_name, columns in sets.items():
        beta, alone = fit_sets(data, columns)
        rows = {}
        for n, samples in data.items():
            xs, ys = np.concatenate([s["x"] for s in samples]), np.concatenate([s["y"] for s in samples])
            other = alone[[m for m in data if m != n][0]]
            rows[n] = {"decisive": int(len(ys)), "fill_only": float(np.mean(ys > 0.5)), "network_only": float(np.mean(ys < 0.5)),
                       "rule": wrong_share(xs, ys, beta, cfg.threshold),
                       "rule_other_set": wrong_share(xs, ys, other, cfg.threshold),
                       "hole_d1_fill": hole_d1(samples, None, cfg.threshold),
                       "hole_d1_network": hole_d1(samples, np.r_[60.0, np.zeros(len(FEATURES) - 1)], cfg.threshold),
                       "hole_d1_rule": hole_d1(samples, beta, cfg.threshold),
                       "hole_d1_rule_other_set": hole_d1(samples, other, cfg.threshold)}
        report["feature_sets"][fs_name] = {"coefficients": beta.tolist(), "sets": rows,
                                           "per_set_coefficients": {n: b.tolist() for n, b in alone.items()}}
        print(f"\nfeatures {fs_name}: share of decisive hole pixels decided wrongly (fill only / network only / "
              f"fitted rule / fitted on the other set alone); D1-all over the hole pixels (same four):")
        for n, r in rows.items():
            print(f"  {n:<10} {r['decisive']:>7} px: {r['fill_only']:.3f} / {r['network_only']:.3f} / {r['rule']:.3f} / "
                  f"{r['rule_other_set']:.3f};  D1 {r['hole_d1_fill']:.3f} / {r['hole_d1_network']:.3f} / "
                  f"{r['hole_d1_rule']:.3f} / {r['hole_d1_rule_other_set']:.3f}")
    # The coefficients in use now (FusionConfig's defaults), on the same pixels: the refit replaces
    # them only where it decides these GT-free sets' holes better.
    current = np.asarray(cfg.coefficients)
    report["current"] = {n: {"rule": wrong_share(np.concatenate([s["x"] for s in v]), np.concatenate([s["y"] for s in v]),
                                                 current, cfg.threshold),
                             "hole_d1_rule": hole_d1(v, current, cfg.threshold)} for n, v in data.items()}
    print("\ncurrent FusionConfig coefficients: " + "; ".join(
        f"{n} wrong {r['rule']:.3f}, hole D1 {r['hole_d1_rule']:.3f}" for n, r in report["current"].items()))
    chosen = report["feature_sets"]["all"]["coefficients"]
    refit = report["feature_sets"]["all"]["sets"]
    better = all(refit[n]["hole_d1_rule"] < report["current"][n]["hole_d1_rule"] for n in data)
    report["recommendation"] = "replace" if better else "keep"
    print(f"recommendation: {report['recommendation']} the current coefficients (the refit decides the holes of "
          f"{'both sets' if better else 'not both sets'} better: hole D1 " + ", ".join(
              f"{n} {refit[n]['hole_d1_rule']:.3f} against {report['current'][n]['hole_d1_rule']:.3f}" for n in data) + ")")
    report["coefficients"] = chosen
    report["seconds"] = time.perf_counter() - t0
    print("\ncoefficients (FusionConfig.coefficients, features 'all'):")
    print("    " + ", ".join(f"{b:.3f}" for b in chosen))
    for f, b in zip(FEATURES, chosen):
        print(f"  {f:<16} {b:+.3f}")
    print("[fusion] config line:  coefficients = [" + ", ".join(f"{b:.3f}" for b in chosen) + "]")
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"\nwrote {args.out} ({report['seconds']:.0f} s)")


if __name__ == "__main__":
    main()
