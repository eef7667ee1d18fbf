"""The slow part of every depth benchmark, done once per frame and checkpoint: SGBM's and the network's passes.

`passes(net, frame, cache)` returns SGBM's unchecked disparities of both views (default SgbmConfig)
and the network's disparities of both views (`net_l`, `net_r`), kept in
`cache/<first 12 hex of the checkpoint's sha256>/<frame_id>.npz`, so a new checkpoint never reads
another's passes.  Everything the sgbm, stereonet and fused backends compute from them (the fused
disparity, each backend's frame confidence) is then recomputed in milliseconds by the same pure
functions the backends call (`stereonet.fusion.fused_disparity`, `stereonet.confidence`).

    p = passes(net, frame, Path("runs/passes/real"))   # {"d_l", "d_r", "net_l", "net_r"}
    disparity, confidence = from_passes("fused", frame, p)  # what make_backend("fused")(frame) gives

`from_passes` must give what the backends give (tests/test_benchmarks_stereo_passes.py checks it
against each backend's own run).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pipeline.depth.backends import depth_from_disparity, frame_confidence_of
from stereonet.confidence import TERMS, ConfidenceConfig
from stereonet.evaluate import fill_invalid
from stereonet.fusion import FusionConfig, fused_disparity, network_answered
from stereonet.sgbm import SgbmConfig, lr_check, sgbm_both_views

__all__ = ["KEYS", "passes", "network_answer", "from_passes"]

KEYS = ("d_l", "d_r", "net_l", "net_r")


def passes(net, frame, cache: Path | None) -> dict[str, np.ndarray]:
    """{"d_l", "d_r", "net_l", "net_r"}: (H, W) float32 px each; `net`: a StereoNetBackend (None:
    SGBM only, the net keys missing); cached under `cache` (None: not cached)."""
    tag = net.config()["checkpoint_sha256"][:12] if net is not None else "sgbm-only"
    path = Path(cache) / tag / f"{frame.frame_id}.npz" if cache is not None else None
    if path is not None and path.is_file():
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    d_l, d_r = sgbm_both_views(frame.left, frame.right, SgbmConfig())
    out = {"d_l": np.array(d_l), "d_r": np.array(d_r)}
    if net is not None:
        out["net_l"] = net.disparity(frame.left, frame.right)
        out["net_r"] = net.right_disparity(frame.left, frame.right)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.npz")
        np.savez(tmp, **out)
        tmp.replace(path)
    return out


def network_answer(net: np.ndarray) -> np.ndarray:
    """(H, W) float32: the network's disparity where it answered (x - d >= 0, d > 0, finite), 0 elsewhere
    (what StereoNetBackend.predict returns, and the fused backend reads)."""
    return np.where(network_answered(net), net, 0).astype(np.float32)


def from_passes(backend: str, frame, p: dict[str, np.ndarray], fusion: FusionConfig | None = None,
                confidence: ConfidenceConfig | None = None) -> tuple[np.ndarray, dict]:
    """((H, W) float32 disparity px as benchmarks score it, every invalid pixel filled KITTI-style;
    {"confidence", "terms"}) of backend 'sgbm', 'stereonet' or 'fused' on `frame`, from its passes `p`
    and the default SgbmConfig, by the functions the backend itself calls."""
    fusion, confidence = fusion or FusionConfig(), confidence or ConfidenceConfig()
    sgbm_cfg, fx, baseline = SgbmConfig(), frame.calib.fx, frame.calib.baseline
    trusted = lr_check(p["d_l"], p["d_r"], sgbm_cfg.lr_tolerance)
    if backend == "sgbm":
        r = depth_from_disparity(np.where(trusted, p["d_l"], 0), trusted, fx, baseline)
        filled = fill_invalid(r.disparity, r.valid)
        return filled, frame_confidence_of(frame, filled, np.ones(trusted.shape, bool), r.valid, confidence,
                                           row_filled=True)
    # The network's disparity as its backend's predict() returns it: 0 where x - d < 0 or d <= 0.
    net = network_answer(p["net_l"])
    if backend == "stereonet":
        r = depth_from_disparity(net, net > 0, fx, baseline)
        net_right = p["net_r"] if confidence.weights[TERMS.index("net_lr")] > 0 else None
        conf = frame_confidence_of(frame, r.disparity, r.valid, trusted, confidence, p["d_l"], r.disparity, net_right)
        return fill_invalid(r.disparity, r.valid), conf
    if backend == "fused":
        grey = [cv2.cvtColor(v, cv2.COLOR_RGB2GRAY) for v in (frame.left, frame.right)]
        disp, trusted, _ = fused_disparity(grey[0], grey[1], p["d_l"], p["d_r"], p["net_l"], p["net_r"],
                                           sgbm_cfg.lr_tolerance, fusion)
        r = depth_from_disparity(disp, np.ones(disp.shape, bool), fx, baseline)
        conf = frame_confidence_of(frame, r.disparity, r.valid, trusted, confidence, p["d_l"], net, p["net_r"])
        return fill_invalid(r.disparity, r.valid), conf
    raise ValueError(f"from_passes: unknown backend {backend!r} (sgbm, stereonet, fused)")
