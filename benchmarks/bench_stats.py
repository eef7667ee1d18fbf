"""Benchmark of `qseg-pipeline stats`: seconds over 20,000 frames' per-frame datasets.

What it measures, all in this run on this machine:
- `stats` through the library (load the frame tables of every shard + summarize, overall and by
  split / drive / shard) and through the CLI in a fresh process (`qseg-pipeline stats DIR --json`,
  Python start-up included);
- the baseline: what the same numbers cost without the per-frame count datasets, i.e. reading
  every dense map and quadtree back and recounting, timed per frame on KITTI-sized 1216x352
  frames and scaled to the frame count.

The 20,000 frames are written with the real ShardWriter (256 per shard) but with small 64x64 maps,
because stats never reads the maps: its cost depends on the frame count, not the image size.

Run: `flock /tmp/qseg-heavy.lock python benchmarks/bench_stats.py` (table on stdout, JSON in
benchmarks/out/stats.json).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import click
import numpy as np

from labels.quadtree import IGNORE, class_counts, compile_quadtree, level_counts
from pipeline import __version__
from pipeline.base.io_utils import atomic_write_text
from pipeline.shards.store import LabelledFrame, ShardReader, ShardWriter, index_entry, shard_name, write_index
from pipeline.shard_tools.stats import load_frames, summarize

OUT = Path(__file__).resolve().parent / "out"


def _label(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A blocky map with a road band and boxes of every size, so every level has leaves."""
    label = np.full((h, w), 3, np.uint8)
    label[h // 2:] = 0
    for size in (h // 2, h // 4, h // 8, h // 16, 2, 1):
        for _ in range(3):
            y, x = rng.integers(0, h - size + 1), rng.integers(0, w - size + 1)
            label[y:y + size, x:x + size] = rng.integers(0, 4)
    label[rng.random((h, w)) < 0.02] = IGNORE
    return label


def _frame(k: int, label: np.ndarray) -> LabelledFrame:
    h, w = label.shape
    return LabelledFrame(
        frame_id=f"bench_{k:06d}", drive=f"drive_{k // 500:03d}", split=("train", "val", "test")[k % 3],
        image=np.zeros((h, w, 3), np.uint8), label=label, levels=compile_quadtree(label, 6),
        calib=np.array([700.0, 700.0, w / 2, h / 2, 0.54]), crop=np.array([0, 0, w, h], np.int32),
        orig_size=np.array([w, h], np.int32), ground_plane=np.array([0.0, -1.0, 0.0, 1.65]), ground_surface=np.array([1.65] * 6 + [0.0, 0.0]), ground_source=0)


def write_shards(out: Path, frames: int, size: tuple[int, int], per_shard: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    attrs = {"config": {"bench": True}, "config_hash": "b" * 64, "manifest_hash": "m" * 64, "depth_backend": "gt"}
    entries, k = [], 0
    for g in range(-(-frames // per_shard)):
        path = out / shard_name(g)
        with ShardWriter(path, height=size[0], width=size[1], num_levels=6, attrs=attrs) as writer:
            for _ in range(min(per_shard, frames - k)):
                writer.add(_frame(k, _label(rng, *size)))
                k += 1
        entries.append(index_entry(path))
    write_index(out, {"schema_version": 1, "config_hash": "b" * 64, "manifest_hash": "m" * 64,
                      "num_frames": k, "image_height": size[0], "image_width": size[1], "num_levels": 6,
                      "shards": entries})


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


def recount(directory: Path) -> float:
    """Seconds per frame to recount classes and levels from the stored maps and quadtrees."""
    readers = [ShardReader(p) for p in sorted(directory.glob("*.h5"))]
    n = sum(len(r) for r in readers)
    t = time.perf_counter()
    for reader in readers:
        for i in range(len(reader)):
            class_counts(reader.read_label(i))
            level_counts(reader.read_levels(i))
    return (time.perf_counter() - t) / n


@click.command()
@click.option("--frames", default=20000, show_default=True, help="Frames in the stats data set.")
@click.option("--baseline-frames", default=32, show_default=True, help="KITTI-sized frames for the baseline.")
@click.option("--repeat", default=3, show_default=True, help="Timed repetitions (best is reported).")
def main(frames: int, baseline_frames: int, repeat: int) -> None:
    with tempfile.TemporaryDirectory(prefix="qseg-bench-stats-") as tmp:
        big, kitti = Path(tmp) / "big", Path(tmp) / "kitti"
        t = time.perf_counter()
        write_shards(big, frames, (64, 64), per_shard=256)
        write_s = time.perf_counter() - t
        write_shards(kitti, baseline_frames, (352, 1216), per_shard=baseline_frames, seed=1)
        load_s = best_of(lambda: load_frames([big]), repeat)
        table = load_frames([big]).table
        summ = {by or "all": best_of(lambda: summarize(table, by=by), repeat)
                for by in (None, "split", "drive", "shard")}
        cli = [sys.executable, "-m", "pipeline.cli", "stats", str(big), "--json", "--by", "drive"]
        cli_s = best_of(lambda: subprocess.run(cli, check=True, capture_output=True), repeat)
        startup_s = best_of(lambda: subprocess.run([sys.executable, "-m", "pipeline.cli", "--help"], check=True,
                                                   capture_output=True), repeat)
        per_frame = recount(kitti)
    result = {
        "qseg_version": __version__, "frames": frames, "shards": -(-frames // 256),
        "write_seconds": write_s, "load_seconds": load_s, "summarize_seconds": summ,
        "cli_seconds": cli_s, "cli_startup_seconds": startup_s,
        "baseline_recount_seconds_per_frame_1216x352": per_frame,
        "baseline_recount_seconds_extrapolated": per_frame * frames,
        "speedup_vs_recount": per_frame * frames / (load_s + summ["all"]),
    }
    rows = [
        ("load frame tables (library)", load_s),
        *((f"summarize {k}", v) for k, v in summ.items()),
        ("CLI end to end, --by drive (fresh process)", cli_s),
        ("  of which start-up (qseg-pipeline --help)", startup_s),
        (f"baseline: recount maps+trees, x{frames} frames", per_frame * frames),
    ]
    print(f"stats over {frames} frames in {result['shards']} shards (256 per shard)")
    for name, sec in rows:
        print(f"  {name:<48} {sec:9.3f} s")
    print(f"  baseline per frame at 1216x352: {per_frame * 1e3:.2f} ms; speed-up {result['speedup_vs_recount']:.0f}x")
    OUT.mkdir(parents=True, exist_ok=True)
    atomic_write_text(OUT / "stats.json", json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()
