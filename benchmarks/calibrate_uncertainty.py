"""The fused backend's disparity sigma, checked without ground truth on a root's unlabelled pairs.

For every pair of ROOT (default: the 20 KITTI odometry pairs in ../shared/realdata) it runs SGBM
(both views, left-right check) and the network (both views), then, on SGBM's trusted pixels, where
SGBM stands in for the truth:

- fits sigma = base + per_lr * (the network's left-right inconsistency) pooled over all pairs
  (`stereonet.uncertainty.fit_sigma_model`, the quantile of UncertaintyConfig): these are the fixed
  numbers `UncertaintyConfig.sigma_base / sigma_per_lr` fall back to, and per pair (what the backend
  fits on every frame);
- reports the share of trusted pixels within the pooled and the per-pair sigma (target: the quantile);
- estimates `UncertaintyConfig.hole_factor`: the fused backend uses the network only in SGBM's holes,
  where it errs more than on the trusted pixels its sigma is fitted on.  A second SGBM with a wider
  window and a looser uniqueness test (--check-block-size, --check-uniqueness) matches, left-right
  consistently, some of the default SGBM's holes; there the quantile of |d_net - d_check| / sigma is
  the factor (pooled over the pairs; the check matcher's own errors make it err on the high side);
- estimates `UncertaintyConfig.edge_radius`: the share of trusted pixels where the network is off by
  more than 3 px, by distance to the nearest edge of the network's disparity (3 x 3 spread above
  `edge_jump`); the radius is the first distance whose share is within one point of the plateau
  (the median share from 10 to 20 px; further out the share rises again: those are the insides of
  large textureless regions, road centre, sky and walls, not the surroundings of an edge);
- fits the labels' road surface (`labels.road_fit.fit_road`) three ways (SGBM's pixels, all fused pixels,
  fused pixels with sigma within the labels' disparity tolerance) and reports the spread of its camera
  height (to its least-squares plane) and that plane's normal over the pairs: on consecutive frames of
  one drive the rig barely moves, so a smaller spread is a more precise fit.

Prints a summary and writes benchmarks/out/uncertainty.json.  Usage:

    python benchmarks/calibrate_uncertainty.py --checkpoint stereonet-real.pt [ROOT]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from labels.config import LabelConfig
from labels.road_fit import fit_road
from pipeline.inputs.manifest import manifest_or_root
from pipeline.depth.backends import FusedBackend
from stereonet.sgbm import SgbmConfig, lr_check, sgbm_both_views, sgbm_disparity
from stereonet.uncertainty import disparity_edges, disparity_sigma, fit_sigma_model, lr_inconsistency

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import ODOMETRY_ROOT  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "uncertainty.json"


def pair_samples(backend: FusedBackend, frame, check: SgbmConfig) -> dict[str, np.ndarray]:
    """1-D samples of one pair: `err` = net - sgbm and `lr` on the pixels both SGBM (checked) and the
    network answer, with `edge_dist` there; `hole_err` = net - check matcher and `hole_lr` in SGBM's holes the check matches."""
    d_l, d_r = sgbm_both_views(frame.left, frame.right, backend.sgbm.cfg)
    trusted = lr_check(d_l, d_r, backend.sgbm.cfg.lr_tolerance)
    net = backend.net(frame)
    lr = lr_inconsistency(net.disparity, backend.net.right_disparity(frame.left, frame.right))
    use = trusted & net.valid & np.isfinite(lr)
    d_check, checked = sgbm_disparity(frame.left, frame.right, check)
    hole = checked & ~trusted & net.valid & np.isfinite(lr)
    dist = edge_distance(net.disparity, backend.uncertainty.edge_jump)
    return {"err": (net.disparity - d_l)[use], "lr": lr[use], "edge_dist": dist[use],
            "hole_err": (net.disparity - d_check)[hole], "hole_lr": lr[hole]}


def edge_distance(disparity: np.ndarray, jump: float) -> np.ndarray:
    """(H, W) float32: px (chessboard, as edge_spread's square window) to the nearest edge pixel
    (`stereonet.uncertainty.disparity_edges`) of the disparity."""
    edge = disparity_edges(disparity, jump)
    return cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_C, 3)


def edge_radius(err: np.ndarray, dist: np.ndarray, max_dist: int = 30) -> tuple[int, list[float]]:
    """(radius, share of |err| > 3 px at each distance 0..max_dist): the first distance whose share is
    within one point of the plateau, the median share over distances 10..20."""
    bad = np.abs(err) > 3
    share = [float(bad[dist == k].mean()) if (dist == k).any() else float("nan") for k in range(max_dist + 1)]
    plateau = float(np.nanmedian(share[10:21]))
    radius = next(k for k, v in enumerate(share) if v <= plateau + 0.01)
    return radius, share


def plane_rows(backend: FusedBackend, frame, config: LabelConfig) -> dict[str, list[float]]:
    """Camera height and normal of the road surface's least-squares plane, fitted three ways, for one frame."""
    fused = backend(frame)
    sgbm = backend.sgbm(frame)
    ways = {"sgbm pixels": (sgbm.depth, sgbm.valid), "fused, all pixels": (fused.depth, fused.valid),
            "fused, sigma <= tolerance": (fused.depth, fused.valid & (fused.uncertainty <= config.disparity_tolerance))}
    rows = {}
    for name, (depth, valid) in ways.items():
        plane = fit_road(depth, valid & np.isfinite(depth), frame.calib, config).plane
        rows[name] = [float(-plane[3]), *map(float, plane[:3])]
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", nargs="?", default=str(ODOMETRY_ROOT), help="KITTI root or manifest of unlabelled pairs")
    parser.add_argument("--checkpoint", required=True, help="the stereonet checkpoint of the fused backend")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--check-block-size", type=int, default=11, help="window of the check matcher (default 5 x 2 + 1)")
    parser.add_argument("--check-uniqueness", type=int, default=5, help="uniqueness ratio of the check matcher (default 10 / 2)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    manifest = manifest_or_root(args.root)
    backend = FusedBackend(args.checkpoint, "cpu")
    cfg, labels = backend.uncertainty, LabelConfig(disparity_tolerance=1.0)
    check = SgbmConfig(block_size=args.check_block_size, uniqueness_ratio=args.check_uniqueness)
    errors, lrs, dists, per_pair, planes, hole_ratios = [], [], [], [], {}, []
    for i in range(len(manifest.rows)):
        frame = manifest.load_frame(i)
        samples = pair_samples(backend, frame, check)
        err, lr = samples["err"], samples["lr"]
        errors.append(err)
        lrs.append(lr)
        dists.append(samples["edge_dist"])
        model = fit_sigma_model(err, lr, cfg.quantile, cfg.bands)
        hole_ratios.append(np.abs(samples["hole_err"]) / disparity_sigma(samples["hole_lr"], model))
        per_pair.append({"frame": frame.frame_id, "model": model,
                         "covered": float(np.mean(np.abs(err) <= disparity_sigma(lr, model))),
                         "hole_samples": int(len(samples["hole_err"])),
                         "hole_factor": float(np.quantile(hole_ratios[-1], cfg.quantile))})
        for name, row in plane_rows(backend, frame, labels).items():
            planes.setdefault(name, []).append(row)
    err, lr = np.concatenate(errors), np.concatenate(lrs)
    pooled = fit_sigma_model(err, lr, cfg.quantile, cfg.bands)
    pooled_cover = [float(np.mean(np.abs(e) <= disparity_sigma(r, pooled))) for e, r in zip(errors, lrs)]
    spread = {name: {"height_mean": float(np.mean(v, axis=0)[0]), "height_std": float(np.std(v, axis=0)[0]),
                     "normal_std": np.std(v, axis=0)[1:].tolist()} for name, v in planes.items()}
    print(f"{len(per_pair)} pairs, {len(err)} trusted pixels, quantile {cfg.quantile}")
    print(f"pooled model: sigma = {pooled[0]:.3f} + {pooled[1]:.3f} * lr px "
          f"(covers {np.mean(pooled_cover):.3f} of the trusted pixels per pair, min {min(pooled_cover):.3f})")
    bases, slopes = np.array([p["model"] for p in per_pair]).T
    hole_factor = float(np.quantile(np.concatenate(hole_ratios), cfg.quantile))
    print(f"hole factor: {hole_factor:.3f} (per pair {min(p['hole_factor'] for p in per_pair):.3f}.."
          f"{max(p['hole_factor'] for p in per_pair):.3f}; {sum(p['hole_samples'] for p in per_pair)} checked hole pixels)")
    print(f"per-pair models: base {bases.min():.3f}..{bases.max():.3f}, per_lr {slopes.min():.3f}..{slopes.max():.3f}, "
          f"covering {min(p['covered'] for p in per_pair):.3f}..{max(p['covered'] for p in per_pair):.3f}")
    radius, share = edge_radius(err, np.concatenate(dists))
    print(f"edge radius: {radius} px (share of trusted pixels off by > 3 px at 0, 2, 4, .. 30 px from an edge: "
          + " ".join(f"{100 * v:.1f}" for v in share[::2]) + " %)")
    for name, s in spread.items():
        print(f"road plane from {name:27s}: camera height {s['height_mean']:.3f} m, std {s['height_std']:.4f} m; "
              f"normal std x {s['normal_std'][0]:.4f} z {s['normal_std'][2]:.4f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"root": args.root, "checkpoint": args.checkpoint, "config": cfg.to_dict(),
                               "pooled": pooled, "pooled_covered": pooled_cover, "hole_factor": hole_factor,
                               "edge_radius": radius, "edge_bad_share": share,
                               "check_sgbm": check.to_dict(), "per_pair": per_pair,
                               "planes": spread}, indent=1))
    os.replace(tmp, OUT)
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
