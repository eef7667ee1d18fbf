"""Labelling speed per step at 1216x352 (KITTI's crop) and on-disk size, measured in one run.

Steps per frame: read (decode the PNGs), depth (sgbm backend), segment (crop, road-plane fit,
class map), quadtree (compile), encode (deflate + checksum of the image and map chunks, done in the
worker), write (the writing process: append the encoded chunks, quadtree and metadata to a shard).
The 30 ms target covers segment + quadtree + encode + write.
End to end: frames/s of a whole `run_labelling` with --workers 1 and 2.  Sizes: bytes per frame of
the label map and the quadtree in the shard against the dense map as PNG (cv2, level 9), the
baseline.  Quality: IoU per class of the `--depth gt` labels against the renderer's truth (target:
every class >= 0.98).  Prints a table and writes benchmarks/out/labels.json.  Usage (a heavy job: ~1-2 min):
    flock /tmp/qseg-heavy.lock python benchmarks/bench_labels.py [--frames 8]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import cv2
import h5py
import numpy as np

from labels.config import LabelConfig
from labels.ground import frame_seed
from labels.quadtree import IGNORE, CLASS_NAMES, compile_quadtree
from labels.segment import segment_depth
from pipeline import __version__
from pipeline.commands.labels import DISPARITY_TOLERANCE
from pipeline.labelling import RunConfig, run_labelling
from pipeline.labelling_work import frame_geometry, target_size
from pipeline.manifest import manifest_or_root
from pipeline.shards import LabelledFrame, ShardReader, ShardWriter, encode_frame, read_index
from pipeline.synth import SynthConfig, load_truth, write_synth
from stereonet.backends import make_backend

OUT = Path(__file__).resolve().parent / "out" / "labels.json"
TARGET_MS = 30.0  # segment + quadtree + write, per frame, one core
GT_MIN_IOU = 0.98  # --depth gt labels against the renderer's truth, every class (issue 14)


def ms(seconds: list[float]) -> float:
    return float(np.median(seconds) * 1000)


def per_step(root: Path, tmp: Path) -> tuple[dict[str, float], list[LabelledFrame]]:
    """Median ms per step over the frames of `root`, one process, sgbm depth."""
    manifest, backend, config = manifest_or_root(root), make_backend("sgbm"), LabelConfig()
    target = target_size(list(zip(manifest.rows["width"], manifest.rows["height"])), config)
    steps: dict[str, list[float]] = {k: [] for k in ("read", "depth", "segment", "quadtree", "encode", "write")}
    frames = []
    for i in range(len(manifest.rows)):
        t0 = time.perf_counter()
        frame = manifest.load_frame(i)
        t1 = time.perf_counter()
        result = backend(frame)
        t2 = time.perf_counter()
        geom = frame_geometry(frame.left.shape[1], frame.left.shape[0], target, config)
        depth, valid = geom.per_pixel(result.depth), geom.per_pixel(result.valid)
        label, fit = segment_depth(depth, valid, geom.calib(frame.calib), config, frame_seed(frame.frame_id))
        t3 = time.perf_counter()
        levels = compile_quadtree(label, config.num_levels)
        t4 = time.perf_counter()
        labelled = LabelledFrame(frame.frame_id, frame.drive, "train", geom.image(frame.left), label, levels,
                                 geom.calib(frame.calib).as_array(), np.array(geom.crop, np.int32),
                                 np.array([frame.left.shape[1], frame.left.shape[0]], np.int32), fit.plane, fit.source)
        frames.append(encode_frame(labelled, store_depth=False))  # the chunks' deflate, done in the worker
        t5 = time.perf_counter()
        for k, dt in zip(("read", "depth", "segment", "quadtree", "encode"), (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4)):
            steps[k].append(dt)
    # The write step (the one writing process): the whole shard (open, appends of the encoded
    # chunks, small datasets and quadtree, close), per frame.
    h, w = frames[0].label.shape
    for _ in range(3):
        start = time.perf_counter()
        with ShardWriter(tmp / "bench.h5", height=h, width=w, num_levels=6, attrs={}) as writer:
            for f in frames:
                writer.add(f)
        steps["write"].append((time.perf_counter() - start) / len(frames))
    return {k: ms(v) for k, v in steps.items()}, frames


def sizes(shard: Path, frames: list[LabelledFrame]) -> dict[str, float]:
    """Bytes per frame on disk of the label map, the quadtree and the image; PNG of the dense map."""
    with h5py.File(shard, "r") as f:
        n = f["label"].shape[0]
        tree = sum(f[f"quadtree/q{l}/{k}"].id.get_storage_size() for l in range(6) for k in ("yx", "value", "offsets"))
        label, image = f["label"].id.get_storage_size(), f["image"].id.get_storage_size()
    png = [len(cv2.imencode(".png", fr.label, [cv2.IMWRITE_PNG_COMPRESSION, 9])[1]) for fr in frames]
    return {"label_bytes": label / n, "quadtree_bytes": tree / n, "image_bytes": image / n,
            "png_label_bytes": float(np.mean(png)), "raw_label_bytes": float(frames[0].label.size)}


def end_to_end(root: Path, tmp: Path, workers: int) -> float:
    out = tmp / f"run-w{workers}"
    # Depth scoring off: a run scores the first 8 GT frames of each shard, which in this 8-frame
    # benchmark would be every frame (a real run: 8 of 256).
    summary = run_labelling(manifest_or_root(root), out, make_backend("sgbm"), LabelConfig(),
                            RunConfig(frames_per_shard=64, workers=workers, progress=False, score_per_shard=0))
    return summary.frames / summary.wall_seconds


def gt_truth_iou(root: Path, tmp: Path) -> dict[str, float]:
    """IoU per class of `--depth gt` labels against the renderer's truth (road mask; exact depth Z
    binned at the close/middle limits elsewhere), over the labelled pixels of every frame.  The
    config is the one `labels --depth gt` uses (its disparity tolerance on the road)."""
    config = LabelConfig(disparity_tolerance=DISPARITY_TOLERANCE["gt"])
    out = tmp / "run-gt"
    run_labelling(manifest_or_root(root), out, make_backend("gt"), config, RunConfig(progress=False))
    inter, union = np.zeros(4), np.zeros(4)
    for entry in read_index(out)["shards"]:
        with ShardReader(out / entry["file"]) as reader:
            for i in range(len(reader)):
                meta = reader.read_meta(i)
                x0, y0, w, h = meta["crop"]
                depth, semantic = (a[y0:y0 + h, x0:x0 + w] for a in load_truth(root, meta["frame_id"]))
                bins = np.digitize(depth, [config.close_max, config.middle_max], right=True) + 1
                truth = np.where(semantic == 0, 0, bins)
                label = reader.read_label(i)
                ok = label != IGNORE
                for c in range(4):
                    inter[c] += ((label == c) & (truth == c) & ok).sum()
                    union[c] += (((label == c) | (truth == c)) & ok).sum()
    return dict(zip(CLASS_NAMES, (inter / union).tolist()))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=8)
    args = parser.parse_args()
    a = np.random.default_rng(0).random(352 * 1216, dtype=np.float32)
    start = time.perf_counter()
    for _ in range(50):
        a * a
    numpy_op_ms = (time.perf_counter() - start) / 50 * 1e3  # how loaded this machine is right now
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        root = tmp / "kitti"
        write_synth(root, SynthConfig(frames=args.frames, layout="raw", width=1242, height=375, seed=0), progress=False)
        steps, frames = per_step(root, tmp)
        size = sizes(tmp / "bench.h5", frames)
        fps = {f"workers_{w}": end_to_end(root, tmp, w) for w in (1, 2)}
        gt_iou = gt_truth_iou(root, tmp)
    ours = steps["segment"] + steps["quadtree"] + steps["encode"] + steps["write"]
    result = {"qseg_version": __version__, "frames": args.frames, "size": "1216x352 (crop of 1242x375)",
              "reference_numpy_op_ms": numpy_op_ms,
              "ms_per_frame": steps, "segment_quadtree_encode_write_ms": ours, "target_ms": TARGET_MS,
              "meets_target": ours < TARGET_MS, "frames_per_second": fps, "bytes_per_frame": size,
              "gt_labels_iou_vs_renderer": gt_iou, "gt_labels_min_iou": GT_MIN_IOU,
              "gt_labels_meet_min": min(gt_iou.values()) >= GT_MIN_IOU}
    print(f"reference: one float32 multiply on 1216x352 = {numpy_op_ms:.3f} ms on this machine now")
    print(f"{'step':<28}{'ms/frame':>10}")
    for k, v in steps.items():
        print(f"{k:<28}{v:>10.1f}")
    print(f"{'segment+quadtree+enc+write':<28}{ours:>10.1f}   target < {TARGET_MS:.0f}: {'met' if ours < TARGET_MS else 'NOT met'}")
    for k, v in fps.items():
        print(f"{'frames/s ' + k:<28}{v:>10.2f}")
    for k, v in size.items():
        print(f"{k:<28}{v:>10.0f}")
    print(f"label+quadtree vs PNG: {(size['label_bytes'] + size['quadtree_bytes']) / size['png_label_bytes']:.2f}x")
    print("--depth gt labels against the renderer's truth, IoU: "
          + ", ".join(f"{k} {v:.3f}" for k, v in gt_iou.items())
          + f" (all >= {GT_MIN_IOU}: {'met' if result['gt_labels_meet_min'] else 'NOT met'})")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
