"""D1-all of SGBM (holes filled), the network alone and the fused backend on the real GT frames, from cached passes.

The seven real frames with GT (`benchmarks/real_frames.py`: five KITTI, two Middlebury) are scored
only after the fusion coefficients were fitted without them (`benchmarks/calibrate_fusion.py`); this
prints one row per frame and the KITTI mean, for the default FusionConfig or for the coefficients
of a calibrate_fusion.py output (`--fit`), recomputing each backend from its SGBM and network
passes (`stereo_passes.from_passes`, the backends' own functions; passes cached under --cache by
the checkpoint's hash, so scoring a refit of the same checkpoint takes seconds).  --synthetic N
first scores N synthetic scenes with exact GT (calibrate_fusion.py's, seed 2020), the set on which a
fusion choice is made before the real frames are looked at; --border scores another rule at the
image border (FusionConfig.border: the nearer of the network's guess and the row fill, the guess, the fill).  Writes
benchmarks/out/fusion_real.json.

    python benchmarks/bench_fusion.py --cache runs/passes [--checkpoint NEW.pt] [--fit benchmarks/out/fusion.json]
        [--synthetic 12] [--border nearer|network|fill]
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.depth.backends import StereoNetBackend
from pipeline.base.io_utils import atomic_write_text
from pipeline.depth.shipped import default_checkpoint
from stereonet.evaluate import disparity_metrics
from stereonet.fusion import BORDER_RULES, FusionConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import KITTI_FRAMES, load_real_frame, real_frame_names  # noqa: E402
from stereo_passes import from_passes, passes  # noqa: E402
from synth_frames import FUSION_SYNTH_ROOT, synthetic_manifest  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "fusion_real.json"
BACKENDS = ("sgbm", "stereonet", "fused")


def score(net, frame, cache: Path | None, fusion: FusionConfig) -> dict[str, float]:
    """{backend: D1-all} of one frame with GT, from its (cached) passes."""
    p = passes(net, frame, cache)
    return {b: disparity_metrics(from_passes(b, frame, p, fusion=fusion)[0], frame.gt_disparity)["d1_all"]
            for b in BACKENDS}


def synthetic_rows(net, count: int, cache: Path | None, fusion: FusionConfig) -> dict[str, dict[str, float]]:
    """D1-all per backend on `count` synthetic scenes (exact GT), one table."""
    man = synthetic_manifest(FUSION_SYNTH_ROOT, max(count, 12), "1242x375", 2020, "stereo2015")
    rows = {}
    for i in range(min(count, len(man))):
        frame = man.load_frame(i)
        rows[frame.frame_id] = score(net, frame, cache, fusion)
    mean = {b: float(np.mean([r[b] for r in rows.values()])) for b in BACKENDS}
    print(f"{f'synthetic mean ({len(rows)})':<22}" + "".join(f"{100 * mean[b]:>11.1f}" for b in BACKENDS))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint (default: the shipped one)")
    parser.add_argument("--fit", default=None, help="a calibrate_fusion.py JSON: score its coefficients")
    parser.add_argument("--cache", default=None, help="keep each frame's SGBM and network passes here (by checkpoint hash)")
    parser.add_argument("--synthetic", type=int, default=0, help="also score this many synthetic scenes (exact GT)")
    parser.add_argument("--border", choices=BORDER_RULES, default=FusionConfig().border,
                        help="the image border's holes: the nearer of the network's guess and the row fill, the guess or the fill")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    net = StereoNetBackend(default_checkpoint(args.checkpoint), "cpu")
    fusion = FusionConfig(border=args.border)
    if args.fit:
        fusion = replace(fusion, coefficients=tuple(json.loads(Path(args.fit).read_text())["coefficients"]))
    cache = Path(args.cache) if args.cache else None
    print(f"{'frame':<22}" + "".join(f"{b:>11}" for b in BACKENDS) + "   (D1-all %)")
    synthetic = synthetic_rows(net, args.synthetic, cache / "synthetic" if cache else None, fusion) if args.synthetic else {}
    rows = {}
    for name in real_frame_names():
        frame = load_real_frame(name)
        rows[name] = score(net, frame, cache / "real" if cache else None, fusion)
        print(f"{name:<22}" + "".join(f"{100 * rows[name][b]:>11.1f}" for b in BACKENDS), flush=True)
    mean = {b: float(np.mean([rows[n][b] for n in KITTI_FRAMES])) for b in BACKENDS}
    print(f"{'KITTI mean':<22}" + "".join(f"{100 * mean[b]:>11.1f}" for b in BACKENDS))
    worse = [n for n, r in rows.items() if r["fused"] > r["sgbm"]]
    print(f"fused above SGBM-filled on: {', '.join(worse) or 'none'}")
    report = {"checkpoint": str(net.checkpoint), "checkpoint_sha256": net.config()["checkpoint_sha256"],
              "fusion": fusion.to_dict(), "d1_all": rows, "kitti_mean": mean, "fused_worse_than_sgbm": worse,
              "synthetic_d1_all": synthetic}
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
