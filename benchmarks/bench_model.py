"""Cost of the quadtree network, sparse decoder vs its dense twin, measured in one run.

For each image size, encoder and active-set source (quadtrees of synthetic road-scene label maps
compiled by labels.quadtree, and random trees with the level distribution of the paper's Table III
for that encoder: pipeline.report.paper_figures.table3_leaf_area), batch 1:
  FLOPs (torch.utils.flop_counter.FlopCounterMode: convs and the gather-matmuls; BN/ReLU not counted),
  wall-clock (best of --reps, median beside it, after one warm-up) of the decoder alone and of the whole model,
  peak memory (peak RSS rise over the RSS before the call, measured after all timings with glibc told to
  mmap blocks >= 64 KiB, so freed tensors return to the OS and the peak is the call's, not the cache's),
for inference (eval, no_grad, the active set imposed) and a training step (forward + loss + backward).
The dense decoder's work does not depend on the active set, so it is measured once per size/encoder.

    flock /tmp/qseg-heavy.lock python benchmarks/bench_model.py            # table + benchmarks/out/model.json
    python benchmarks/bench_model.py --sizes 640x192 --encoders resnet18 --reps 1   # a quick look
"""

from __future__ import annotations

import ctypes
import gc
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import click
import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from model_scenes import distribution_targets, level_stats, road_scene_labels, tree_targets  # noqa: E402

import pipeline  # noqa: E402
from pipeline.base.io_utils import atomic_write_text  # noqa: E402
from pipeline.report.paper_figures import table3_leaf_area  # noqa: E402
from pipeline.base.sizes import SizeError, parse_size  # noqa: E402
from train.config import ModelConfig  # noqa: E402
from train.loss import quadtree_loss  # noqa: E402
from train.model import build_model  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "model.json"


def _status_bytes(key: str) -> int:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key):
                return int(line.split()[1]) * 1024
    raise RuntimeError(f"/proc/self/status has no {key}")


def peak_rss_rise(fn) -> int:
    """Bytes: peak RSS during fn() minus RSS just before (VmHWM reset through /proc/self/clear_refs)."""
    gc.collect()
    ctypes.CDLL("libc.so.6").malloc_trim(0)  # hand cached free heap pages back, so they cannot hide a peak
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    base = _status_bytes("VmRSS")
    fn()
    return _status_bytes("VmHWM") - base


def count_flops(fn) -> int:
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def make_calls(model, image, targets, weights):
    """The four measured calls: decoder / whole model, inference / training step."""
    with torch.no_grad():
        feats = {s: f.detach() for s, f in model.encoder((image - model.mean) / model.std).items()}
    x = (image - model.mean) / model.std

    def dec_infer():
        model.eval()
        with torch.no_grad():
            model.decoder(feats, x, targets)

    def model_infer():
        model.eval()
        with torch.no_grad():
            model(image, targets)

    def dec_train():
        model.train()
        model.zero_grad(set_to_none=True)
        out = model.decoder(feats, x, targets)
        quadtree_loss(out, targets, weights)[0].backward()

    def model_train():
        model.train()
        model.zero_grad(set_to_none=True)
        quadtree_loss(model(image, targets), targets, weights)[0].backward()

    return {"decoder_infer": dec_infer, "model_infer": model_infer,
            "decoder_train": dec_train, "model_train": model_train}


CALLS = ("decoder_infer", "model_infer", "decoder_train", "model_train")


def measure_time_flops(calls: dict, reps: int) -> dict:
    """calls: variant -> make_calls(...).  Returns variant -> {call_s, call_times_s, call_gflops}.

    Per call, each variant first runs under the FLOP counter (which doubles as the warm-up); then the
    variants' timed repetitions are interleaved, so a load change on this shared machine hits dense
    and sparse alike; the best (and the median) is kept."""
    result: dict[str, dict] = {name: {} for name in calls}
    for call in CALLS:
        for name, fns in calls.items():
            result[name][f"{call}_gflops"] = count_flops(fns[call]) / 1e9
        times: dict[str, list[float]] = {name: [] for name in calls}
        for _ in range(reps):
            for name, fns in calls.items():
                t0 = time.perf_counter()
                fns[call]()
                times[name].append(time.perf_counter() - t0)
        for name in calls:
            # The best of the repetitions is the table's number: on a shared machine the slower runs
            # measure the neighbours; the median is kept beside it.
            result[name][f"{call}_s"] = min(times[name])
            result[name][f"{call}_median_s"] = statistics.median(times[name])
            result[name][f"{call}_times_s"] = [round(t, 4) for t in times[name]]
    return result


def measure_memory(calls: dict) -> dict:
    """variant -> {call_peak_mb}: one run each, after glibc is told to mmap every block >= 64 KiB
    (then a freed tensor goes back to the OS, and the RSS peak is the call's, not the cache's)."""
    ctypes.CDLL("libc.so.6").mallopt(-3, 64 * 1024)  # M_MMAP_THRESHOLD
    return {name: {f"{call}_peak_mb": peak_rss_rise(fns[call]) / 2**20 for call in CALLS}
            for name, fns in calls.items()}


def active_sets(height: int, width: int, seed: int, encoder: str) -> dict:
    """Two batch-1 trees: a synthetic scene's quadtree, and one with the paper's Table III for `encoder`."""
    return {"synthetic-quadtree": tree_targets([road_scene_labels(height, width, seed)]),
            "table3-distribution": distribution_targets(height, width, table3_leaf_area(encoder), seed)}


def build_groups(sizes, encoders, seed: int) -> list[dict]:
    """One group per size and encoder: dense and sparse models with the same weights, their calls."""
    groups = []
    for width, height in sizes:
        image = torch.rand(1, 3, height, width, generator=torch.Generator().manual_seed(seed))
        for encoder in encoders:
            sets = active_sets(height, width, seed, encoder)
            torch.manual_seed(seed)
            sparse = build_model(ModelConfig(arch="sparse", encoder=encoder))
            dense = build_model(ModelConfig(arch="dense", encoder=encoder))
            dense.load_state_dict(sparse.state_dict())
            w = sparse.cfg.level_weights
            # The dense decoder computes every cell whatever the active set: measured once.
            calls = {"dense": make_calls(dense, image, next(iter(sets.values())), w)}
            calls.update({src: make_calls(sparse, image, tg, w) for src, tg in sets.items()})
            groups.append({"size": (width, height), "encoder": encoder, "sets": sets, "calls": calls})
    return groups


def run(sizes, encoders, reps: int, seed: int) -> list[dict]:
    groups = build_groups(sizes, encoders, seed)
    for g in groups:
        g["result"] = measure_time_flops(g["calls"], reps)
        print(f"timed {g['size']} {g['encoder']}: " + ", ".join(
            f"{name} {call} {r[call + '_s']:.3f}s" for name, r in g["result"].items() for call in ("decoder_infer", "model_train")),
            flush=True)
    for g in groups:  # memory last: the mmap threshold set for it would slow the timings down
        for name, mem in measure_memory(g["calls"]).items():
            g["result"][name].update(mem)
    rows = []
    for g in groups:
        (width, height), res = g["size"], g["result"]
        for source, targets in g["sets"].items():
            rows.append({"size": f"{width}x{height}", "encoder": g["encoder"], "active_set": source,
                         "levels": level_stats(targets, height, width), "dense": res["dense"],
                         "sparse": res[source]})
            print_row(rows[-1])
    return rows


def print_row(r: dict) -> None:
    d, s = r["dense"], r["sparse"]
    print(f"\n{r['size']} {r['encoder']} {r['active_set']}: nodes/level {r['levels']['nodes']}, "
          f"leaf area {r['levels']['leaf_area']}")
    print(f"  {'call':<14}{'dense s':>9}{'sparse s':>10}{'speedup':>9}{'dense GF':>10}{'sparse GF':>11}"
          f"{'ratio':>7}{'dense MB':>10}{'sparse MB':>11}")
    for call in ("decoder_infer", "model_infer", "decoder_train", "model_train"):
        ds, ss = d[f"{call}_s"], s[f"{call}_s"]
        df, sf = d[f"{call}_gflops"], s[f"{call}_gflops"]
        print(f"  {call:<14}{ds:>9.3f}{ss:>10.3f}{ds / ss:>8.1f}x{df:>10.1f}{sf:>11.1f}{df / sf:>6.1f}x"
              f"{d[f'{call}_peak_mb']:>10.0f}{s[f'{call}_peak_mb']:>11.0f}")
    sys.stdout.flush()


def markdown_table(rows: list[dict]) -> str:
    """README table: per row, time (s) dense / sparse / speed-up, GFLOPs ratio and peak MB."""
    lines = ["| size | encoder | active set | call | dense s | sparse s | speed-up | dense GFLOPs | sparse GFLOPs "
             "| ratio | dense peak MB | sparse peak MB |", "|" + "---|" * 12]
    for r in rows:
        d, s = r["dense"], r["sparse"]
        for call in CALLS:
            lines.append(f"| {r['size']} | {r['encoder']} | {r['active_set']} | {call} | {d[call + '_s']:.3f} "
                         f"| {s[call + '_s']:.3f} | {d[call + '_s'] / s[call + '_s']:.1f}x | {d[call + '_gflops']:.1f} "
                         f"| {s[call + '_gflops']:.1f} | {d[call + '_gflops'] / s[call + '_gflops']:.1f}x "
                         f"| {d[call + '_peak_mb']:.0f} | {s[call + '_peak_mb']:.0f} |")
    return "\n".join(lines) + "\n"


def model_size(text: str) -> tuple[int, int]:
    """'1216x352' -> (1216, 352); both must be multiples of 32 (the encoder's stride)."""
    try:
        w, h = parse_size(text, "--sizes")
    except SizeError as exc:
        raise click.BadParameter(str(exc)) from exc
    if w % 32 or h % 32:
        raise click.BadParameter(f"{text}: width and height must be multiples of 32")
    return w, h


@click.command()
@click.option("--sizes", default="1216x352,640x192", show_default=True, help="comma-separated WxH")
@click.option("--encoders", default="resnet18,resnet50", show_default=True)
@click.option("--reps", default=5, show_default=True, help="timed repetitions (best and median kept), after a warm-up")
@click.option("--seed", default=0, show_default=True)
@click.option("--threads", default=0, show_default=True, help="torch threads (0: torch's default)")
@click.option("--out", "out_path", default=str(OUT), show_default=True, type=click.Path(dir_okay=False))
def main(sizes: str, encoders: str, reps: int, seed: int, threads: int, out_path: str) -> None:
    """Benchmark FLOPs, wall-clock and peak memory of the sparse decoder against the dense twin.

    Example: flock /tmp/qseg-heavy.lock python benchmarks/bench_model.py --threads 1
    """
    if threads:
        torch.set_num_threads(threads)
    size_list = [model_size(s) for s in sizes.split(",")]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, {platform.processor() or platform.machine()}; "
          "wide rows: the paper's Table III per encoder "
          f"{ {e: [round(a, 4) for a in table3_leaf_area(e)] for e in encoders.split(',')} }", flush=True)
    rows = run(size_list, encoders.split(","), reps, seed)
    report = {"qseg_version": pipeline.__version__, "torch": torch.__version__, "threads": torch.get_num_threads(),
              "machine": platform.machine(), "batch": 1, "reps": reps, "seed": seed,
              "table3_leaf_area_paper": {e: list(table3_leaf_area(e)) for e in encoders.split(",")},
              "memory_method": "peak RSS rise over pre-call RSS (VmHWM reset via /proc/self/clear_refs, "
                               "M_MMAP_THRESHOLD=64KiB set for the memory pass only)",
              "load_average_at_end": list(os.getloadavg()),
              "inference_note": "eval + no_grad with the active set imposed (the tree a model would predict)",
              "rows": rows}
    atomic_write_text(out_path, json.dumps(report, indent=1))
    table = markdown_table(rows)
    atomic_write_text(Path(out_path).with_suffix(".md"), table)
    print("\n" + table + f"\nwrote {out_path} and {Path(out_path).with_suffix('.md')}")


if __name__ == "__main__":
    main()
