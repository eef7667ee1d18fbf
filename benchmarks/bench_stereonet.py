"""StereoNet, the fused backend and SGBM: accuracy on real (and held-out synthetic) frames, and speed, in one run.

Prints a table and writes benchmarks/out/stereonet.json.  Needs the checkpoint of `make stereonet-real`
(or any stereonet checkpoint).
    python benchmarks/bench_stereonet.py [--checkpoint runs/stereonet-real/stereonet.pt] [--synthetic]

- real: the five KITTI frames with GT (2015 000000, 000001, 000005; 2012 000000, 000070) and
  Middlebury 2003 Cones/Teddy from ../shared/realdata (`benchmarks/real_frames.py`), one row per
  frame (disparity only for Middlebury: it has no metric calibration).  These frames' GT only
  scores: no recipe of this repository trains on them;
- synthetic (`--synthetic`): frames rendered with a seed the training set never used (`--heldout`, made if missing);
- speed: seconds per 1242x375 pair for each backend, the same frame, the same thread count, and of the
  network's pass alone (`network pass`: StereoNetBackend.predict, what the backend adds SGBM and a mirrored pass to).
Invalid pixels are filled KITTI-style before scoring; `density` says how much each backend returned.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import torch

from pipeline import __version__
from pipeline.depth.backends import make_backend
from pipeline.depth.scores import evaluate_frames
from pipeline.base.frames import StereoFrame
from pipeline.base.io_utils import atomic_write_text
from stereonet.evaluate import summarize
from stereonet.sgbm import forget_last_match

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import load_real_frame, metric, real_frame_names  # noqa: E402
from synth_frames import synthetic_manifest  # noqa: E402

REPO = Path(__file__).resolve().parents[1]


def heldout_frames(root: Path, frames: int, seed: int) -> list[StereoFrame]:
    man = synthetic_manifest(root, frames, "640x192", seed, "raw")
    return [man.load_frame(i) for i in range(min(frames, len(man)))]


def accuracy(backends: dict, frames: list[StereoFrame], metric_depth: bool = True) -> dict:
    return {name: summarize(evaluate_frames(frames, b, metric_depth)) for name, b in backends.items()}


def speed(backends: dict, frame: StereoFrame, reps: int, threads: int) -> dict:
    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    out = {}
    for name, backend in backends.items():
        backend(frame)  # warm-up (allocations, oneDNN kernel choice)
        times = []
        for _ in range(reps):
            forget_last_match()  # SGBM remembers the last pair: time a frame it has not matched
            t0 = time.perf_counter()
            backend(frame)
            times.append(time.perf_counter() - t0)
        out[name] = {"s_per_pair_median": float(np.median(times)), "s_per_pair_min": float(np.min(times))}
    return out


def _fmt(v: float) -> str:
    return f"{v:8.3f}" if np.isfinite(v) else "       -"


def print_table(report: dict) -> None:
    print(f"{'set':<22}{'backend':<11}{'frames':>7}{'EPE px':>9}{'D1-all':>9}{'bad-1':>9}{'bad-3':>9}"
          f"{'density':>9}{'absrel':>9}{'delta1':>9}")
    for set_name, by_backend in report["accuracy"].items():
        for name, s in by_backend.items():
            print(f"{set_name:<22}{name:<11}{s['frames']:>7d}" + "".join(
                f" {_fmt(s[k])}" for k in ("epe", "d1_all", "bad1", "bad3", "density", "abs_rel", "delta1")))
    print(f"\nspeed at 1242x375 (load average {report['load_average']:.1f} on {report['cpus']} CPUs at the start):")
    for threads, by_backend in report["speed"].items():
        for name, s in by_backend.items():
            print(f"  {threads} thread(s)  {name:<10} {s['s_per_pair_median']:.3f} s/pair (median), "
                  f"{s['s_per_pair_min']:.3f} s (min)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--checkpoint", default=str(REPO / "runs/stereonet-real/stereonet.pt"))
    parser.add_argument("--synthetic", action="store_true", help="also score held-out synthetic frames")
    parser.add_argument("--heldout", default=str(REPO / "runs/stereonet/heldout"))
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--seed", type=int, default=1000, help="synth seed of the held-out frames")
    parser.add_argument("--reps", type=int, default=5, help="timed repetitions per backend (0: no speed part)")
    parser.add_argument("--threads", type=int, default=1, help="threads for the accuracy part")
    parser.add_argument("--speed-threads", default="1,2", help="thread counts to time, comma-separated")
    parser.add_argument("--out", default=str(REPO / "benchmarks/out/stereonet.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    if not Path(args.checkpoint).is_file():
        raise SystemExit(f"{args.checkpoint}: no checkpoint; run `make stereonet-real` first")
    backends = {"sgbm": make_backend("sgbm"), "stereonet": make_backend("stereonet", args.checkpoint, "cpu"),
                "fused": make_backend("fused", args.checkpoint, "cpu")}
    load_average = os.getloadavg()[0]
    accuracy_sets = {name: accuracy(backends, [load_real_frame(name)], metric_depth=metric(name))
                     for name in real_frame_names()}
    kitti = load_real_frame("KITTI 2015 000005")
    if args.synthetic:
        accuracy_sets["synthetic held-out"] = accuracy(
            backends, heldout_frames(Path(args.heldout), args.frames, args.seed))
    report = {
        "qseg_version": __version__, "threads": args.threads, "load_average": load_average,
        "cpus": os.cpu_count(),
        "backends": {n: b.config() for n, b in backends.items()},
        "heldout": {"root": args.heldout, "seed": args.seed, "frames": args.frames} if args.synthetic else None,
        "accuracy": accuracy_sets,
    }
    # The network's own pass, without the SGBM and mirrored passes its backend adds for the frame confidence.
    timed = {**backends, "network pass": backends["stereonet"].predict}
    report["speed"] = ({int(t): speed(timed, kitti, args.reps, int(t)) for t in args.speed_threads.split(",")}
                       if args.reps > 0 else {})
    print_table(report)
    clean = json.loads(json.dumps(report, default=float).replace("NaN", "null"))
    atomic_write_text(args.out, json.dumps(clean, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
