"""D1-all of SGBM (holes filled), the network alone and the fused backend on the real GT frames, from cached passes.

The seven real frames with GT (`benchmarks/real_frames.py`: five KITTI, two Middlebury) are scored
only after the fusion coefficients were fitted without them (`benchmarks/calibrate_fusion.py`); this
prints one row per frame and the KITTI mean, for the default FusionConfig or for the coefficients
of a calibrate_fusion.py output (`--fit`), recomputing each backend from its SGBM and network
passes (`stereo_passes.from_passes`, the backends' own functions; passes cached under --cache by
the checkpoint's hash, so scoring a refit of the same checkpoint takes seconds).  Writes
benchmarks/out/fusion_real.json.

    python benchmarks/bench_fusion.py --cache runs/passes [--checkpoint NEW.pt] [--fit benchmarks/out/fusion.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline.depth.backends import StereoNetBackend
from pipeline.base.io_utils import atomic_write_text
from pipeline.depth.shipped import default_checkpoint
from stereonet.evaluate import disparity_metrics
from stereonet.fusion import FusionConfig

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import KITTI_FRAMES, load_real_frame, real_frame_names  # noqa: E402
from stereo_passes import from_passes, passes  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "fusion_real.json"
BACKENDS = ("sgbm", "stereonet", "fused")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="stereonet checkpoint (default: the shipped one)")
    parser.add_argument("--fit", default=None, help="a calibrate_fusion.py JSON: score its coefficients")
    parser.add_argument("--cache", default=None, help="keep each frame's SGBM and network passes here (by checkpoint hash)")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    net = StereoNetBackend(default_checkpoint(args.checkpoint), "cpu")
    fusion = FusionConfig()
    if args.fit:
        fusion = FusionConfig(coefficients=tuple(json.loads(Path(args.fit).read_text())["coefficients"]))
    cache = Path(args.cache) / "real" if args.cache else None
    rows = {}
    print(f"{'frame':<22}" + "".join(f"{b:>11}" for b in BACKENDS) + "   (D1-all %)")
    for name in real_frame_names():
        frame = load_real_frame(name)
        p = passes(net, frame, cache)
        rows[name] = {b: disparity_metrics(from_passes(b, frame, p, fusion=fusion)[0], frame.gt_disparity)["d1_all"]
                      for b in BACKENDS}
        print(f"{name:<22}" + "".join(f"{100 * rows[name][b]:>11.1f}" for b in BACKENDS), flush=True)
    mean = {b: float(np.mean([rows[n][b] for n in KITTI_FRAMES])) for b in BACKENDS}
    print(f"{'KITTI mean':<22}" + "".join(f"{100 * mean[b]:>11.1f}" for b in BACKENDS))
    worse = [n for n, r in rows.items() if r["fused"] > r["sgbm"]]
    print(f"fused above SGBM-filled on: {', '.join(worse) or 'none'}")
    report = {"checkpoint": str(net.checkpoint), "checkpoint_sha256": net.config()["checkpoint_sha256"],
              "fusion": fusion.to_dict(), "d1_all": rows, "kitti_mean": mean, "fused_worse_than_sgbm": worse}
    atomic_write_text(args.out, json.dumps(report, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
