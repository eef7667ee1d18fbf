"""Synthetic scene rendering speed, against reading the same frame back, measured in one run.

Prints a table and writes benchmarks/out/bench_synth.json.  Usage:
    python benchmarks/bench_synth.py [--frames 6] [--sizes 1242x375,640x192]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from pipeline import __version__
from pipeline.inputs.kitti import load_frame, scan
from pipeline.base.sizes import parse_size
from pipeline.synth import SynthConfig, write_synth
from pipeline.synth.render import render_frame
from pipeline.synth.scene import drive_style, sample_scene


def bench_size(width: int, height: int, frames: int) -> dict:
    config = SynthConfig(frames=frames, layout="stereo2015", width=width, height=height, seed=0)
    calib = config.calibration()
    render = []
    for i in range(frames):
        style = drive_style(np.random.default_rng([0, i]))
        scene = sample_scene(np.random.default_rng([0, i, 1]), style, 0.01, 0.007, 0.017)
        start = time.perf_counter()
        render_frame(scene, calib, config.camera_height)
        render.append(time.perf_counter() - start)
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        write_synth(Path(tmp) / "k", config, progress=False)
        write_total = time.perf_counter() - start
        records = scan(Path(tmp) / "k")[0]
        read = []
        for rec in records:  # baseline: decoding the same frame (2 images + GT PNG)
            start = time.perf_counter()
            load_frame(Path(tmp) / "k", rec)
            read.append(time.perf_counter() - start)
    return dict(size=f"{width}x{height}", frames=frames, render_s_median=float(np.median(render)),
                render_s_max=float(np.max(render)), synth_cli_s_per_frame=write_total / frames,
                read_back_s_median=float(np.median(read)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--sizes", default="1242x375,640x192")
    args = parser.parse_args()
    a = np.random.default_rng(0).random(375 * 1242, dtype=np.float32)
    start = time.perf_counter()
    for _ in range(50):
        a * a + a
    numpy_op_ms = (time.perf_counter() - start) / 100 * 1e3  # one elementwise op on a 1242x375 image
    rows = [bench_size(*parse_size(s, "--sizes"), args.frames) for s in args.sizes.split(",")]
    print(f"reference: one numpy float32 op on 1242x375 = {numpy_op_ms:.3f} ms on this machine")
    print(f"{'size':>10} {'render s/frame (median)':>24} {'max':>7} {'synth incl. PNG writes':>23} {'read back (baseline)':>21}")
    for r in rows:
        print(f"{r['size']:>10} {r['render_s_median']:>24.3f} {r['render_s_max']:>7.3f} "
              f"{r['synth_cli_s_per_frame']:>23.3f} {r['read_back_s_median']:>21.4f}")
    out = Path(__file__).resolve().parent / "out" / "bench_synth.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(dict(qseg_version=__version__, numpy_op_ms=numpy_op_ms, rows=rows), indent=1) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
