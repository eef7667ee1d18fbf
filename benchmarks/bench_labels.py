"""Labelling speed per step at 1216x352 (KITTI's crop) on real and synthetic frames, two image
encodings side by side, measured in one run.

Sources: `real`, the 20 KITTI odometry frames of sequence 00 in ../shared/realdata (1241x376,
cropped to 1216x352), and `synthetic`, rendered KITTI-format scenes (1242x375).
Encodings: `before`, the baseline, the code as it was before this benchmark looked at real frames
(the image deflated at gzip level 1, the map at 6, the int64 Fletcher-32 and np.bincount class
counts, all copied below), `gzip1` (`--image-gzip 1`: the image at 1, the map at 3) and `stored`,
the default (the image without deflate, fletcher32 only; the map at 3).

Steps per frame (median): read (decode the PNGs), depth (sgbm backend), segment (crop, road-surface
fit, class map), quadtree (compile), encode (the image, map and checksum chunks, done in the
worker), write (the writing process: append the encoded chunks, quadtree and metadata to a shard,
whole shard per frame).  The 30 ms target covers segment + quadtree + encode + write.
Timings are wall clock and, for the stage's steps, also this thread's CPU time, which a shared
machine inflates less.  Per source and encoding also: bytes per frame on disk and frames/s of the
training samples (ShardDataset, augmentation on); for the default also a whole `run_labelling`
with --workers 1 and 2 (frames/s, and the stage's ms/frame as the run reports them).  Quality: IoU
per class of the synthetic frames' `--depth gt` labels against the renderer's truth (target: every
class >= 0.98).  Prints a table and writes
benchmarks/out/labels.json.  Usage (a heavy job: ~2-4 min):
    flock /tmp/qseg-heavy.lock python benchmarks/bench_labels.py [--frames 8] [--real-frames 20]
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import zlib
import os
import sys
import tempfile
import time
from pathlib import Path

import cv2
import h5py
import numpy as np

from labels.config import LabelConfig
from labels.quadtree import IGNORE, CLASS_NAMES, compile_quadtree
from labels.segment import segment_depth
from pipeline import __version__
from pipeline.depth.registry import BACKEND_SPECS
from pipeline.depth.backends import make_backend
from pipeline.inputs.kitti import LAYOUTS, LayoutError, detect_layout
from pipeline.labelling.run import LabelRunConfig, run_labelling
from pipeline.labelling.work import frame_geometry, target_size
from pipeline.inputs.manifest import Manifest, manifest_or_root
from pipeline.shards.store import LabelledFrame, ShardReader, ShardWriter, encode_frame, index_entry, read_index, write_index
import pipeline.shards.store
from pipeline.synth import SynthConfig, load_truth, write_synth
from train.data import Augment, ShardDataset

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import ODOMETRY_ROOT  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "labels.json"
TARGET_MS = 30.0  # segment + quadtree + encode + write, per frame, one core
GT_MIN_IOU = 0.98  # --depth gt labels against the renderer's truth, every class (issue 14)
ENCODINGS = {"before": 1, "gzip1": 1, "stored": None}  # name: the image's gzip level (baseline first)
STAGE = ("segment", "quadtree", "encode", "write")


def ms(seconds: list[float]) -> float:
    return float(np.median(seconds) * 1000)


def real_root(tmp: Path, frames: int) -> Path | None:
    """The odometry frames as a KITTI root the scanner reads (None when they are not beside the
    repo): the odometry layout itself once pipeline.inputs.kitti knows it, until then links in the
    `object` layout (image_2/3, calib/P2 P3, which the odometry calib.txt holds)."""
    sequence = ODOMETRY_ROOT / "dataset" / "sequences" / "00"
    if not sequence.is_dir():
        print(f"{sequence}: the real KITTI odometry frames are not beside the repo; synthetic frames only")
        return None
    if "odometry" in LAYOUTS:
        for candidate in (ODOMETRY_ROOT / "dataset", ODOMETRY_ROOT):
            try:
                if detect_layout(candidate) == "odometry":
                    return candidate
            except LayoutError:
                pass
    root = tmp / "odometry-as-object"
    for sub in ("image_2", "image_3", "calib"):
        (root / "training" / sub).mkdir(parents=True)
    for left in sorted((sequence / "image_2").glob("*.png"))[:frames]:
        os.symlink(left, root / "training" / "image_2" / left.name)
        os.symlink(sequence / "image_3" / left.name, root / "training" / "image_3" / left.name)
        os.symlink(sequence / "calib.txt", root / "training" / "calib" / f"{left.stem}.txt")
    return root


def label_frames(root: Path, frames: int) -> tuple[dict[str, float], list[LabelledFrame]]:
    """Median ms of read, depth, segment and quadtree (wall; segment and quadtree also thread CPU)
    over the first `frames` frames of `root`, and the labelled frames."""
    manifest, backend, config = manifest_or_root(root), make_backend("sgbm"), LabelConfig()
    target = target_size(list(zip(manifest.rows["width"], manifest.rows["height"])), config)
    steps: dict[str, list[float]] = {k: [] for k in ("read", "depth", "segment", "quadtree", "segment_cpu",
                                                     "quadtree_cpu")}
    out = []
    for i in range(min(frames, len(manifest.rows))):
        t0 = time.perf_counter()
        frame = manifest.load_frame(i)
        t1 = time.perf_counter()
        result = backend(frame)
        t2, c2 = time.perf_counter(), time.thread_time()
        geom = frame_geometry(frame.left.shape[1], frame.left.shape[0], target, config)
        depth, valid = geom.per_pixel(result.depth), geom.per_pixel(result.valid)
        label, fit = segment_depth(depth, valid, geom.calib(frame.calib), config)
        t3, c3 = time.perf_counter(), time.thread_time()
        levels = compile_quadtree(label, config.num_levels)
        t4, c4 = time.perf_counter(), time.thread_time()
        out.append(LabelledFrame(frame.frame_id, frame.drive, "train", geom.image(frame.left), label, levels,
                                 geom.calib(frame.calib).as_array(), np.array(geom.crop, np.int32),
                                 np.array([frame.left.shape[1], frame.left.shape[0]], np.int32), fit.plane,
                                 fit.coefficients(), fit.source))
        for k, dt in zip(steps, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, c3 - c2, c4 - c3)):
            steps[k].append(dt)
    return {k: ms(v) for k, v in steps.items()}, out


# --- the baseline: the encoding and counts as the code had them (only here, to be measured) -------

def fletcher32_before(data: bytes) -> int:
    """HDF5's Fletcher-32 as pipeline.shards.codec computed it before: one int64 pass over weights."""
    b = np.frombuffer(data, dtype=np.uint8)
    if len(b) % 2:
        b = np.concatenate([b, np.zeros(1, np.uint8)])
    words = (b[0::2].astype(np.int64) << 8) | b[1::2]
    weights = np.arange(len(words), 0, -1, dtype=np.int64)

    def fold(total: int) -> int:
        return 0 if total == 0 else 1 + (total - 1) % 65535

    return (fold(int((words * weights).sum())) << 16) | fold(int(words.sum()))


def chunk_before(array: np.ndarray, level: int) -> bytes:
    """A uint8 chunk under gzip(level) + fletcher32 (shuffle is a no-op on single bytes)."""
    packed = zlib.compress(np.ascontiguousarray(array).tobytes(), level)
    return packed + fletcher32_before(packed).to_bytes(4, "little")


def class_counts_before(label: np.ndarray) -> np.ndarray:
    counts = np.bincount(label.ravel(), minlength=256)
    return np.array([*counts[:4], counts[255]], dtype=np.int64)


@contextlib.contextmanager
def writer_as(name: str):
    """The shard writer's class counts as encoding `name` had them."""
    current = pipeline.shards.store.class_counts
    if name == "before":
        pipeline.shards.store.class_counts = class_counts_before
    try:
        yield
    finally:
        pipeline.shards.store.class_counts = current


def encode(frame: LabelledFrame, name: str) -> LabelledFrame:
    """One frame's chunks under encoding `name` (see ENCODINGS)."""
    if name == "before":
        chunks = {"image": chunk_before(frame.image, 1), "label": chunk_before(frame.label, 6)}
        return dataclasses.replace(frame, chunks=chunks, image_gzip=1)
    return encode_frame(frame, store_depth=False, image_gzip=ENCODINGS[name])


def encode_and_write(frames: list[LabelledFrame], name: str, shard_dir: Path) -> dict[str, float]:
    """Median ms (wall and thread CPU) of encode per frame and of write (whole shard per frame, 3
    repetitions); leaves the shard and an index in shard_dir."""
    times: dict[str, list[float]] = {k: [] for k in ("encode", "encode_cpu", "write", "write_cpu")}
    encoded = []
    for frame in frames:
        start, cpu = time.perf_counter(), time.thread_time()
        encoded.append(encode(frame, name))
        times["encode"].append(time.perf_counter() - start)
        times["encode_cpu"].append(time.thread_time() - cpu)
    h, w = frames[0].label.shape
    for _ in range(3):
        start, cpu = time.perf_counter(), time.thread_time()
        with writer_as(name), ShardWriter(shard_dir / "shard-00000.h5", height=h, width=w, num_levels=6, attrs={},
                         image_gzip=ENCODINGS[name]) as writer:
            for f in encoded:
                writer.add(f)
        times["write"].append((time.perf_counter() - start) / len(frames))
        times["write_cpu"].append((time.thread_time() - cpu) / len(frames))
    write_index(shard_dir, {"schema_version": 1, "image_height": h, "image_width": w, "num_levels": 6,
                            "shards": [index_entry(shard_dir / "shard-00000.h5")]})
    return {k: ms(v) for k, v in times.items()}


def sizes(shard: Path, frames: list[LabelledFrame]) -> dict[str, float]:
    """Bytes per frame on disk of the image, label map and quadtree; the dense map as PNG (level 9)."""
    with h5py.File(shard, "r") as f:
        n = f["label"].shape[0]
        tree = sum(f[f"quadtree/q{l}/{k}"].id.get_storage_size() for l in range(6) for k in ("yx", "value", "offsets"))
        label, image = f["label"].id.get_storage_size(), f["image"].id.get_storage_size()
    png = [len(cv2.imencode(".png", fr.label, [cv2.IMWRITE_PNG_COMPRESSION, 9])[1]) for fr in frames]
    return {"image_bytes": image / n, "raw_image_bytes": float(frames[0].image.size), "label_bytes": label / n,
            "quadtree_bytes": tree / n, "png_label_bytes": float(np.mean(png))}


def end_to_end(root: Path, out: Path, frames: int, workers: int, image_gzip: int | None) -> dict[str, float]:
    """A whole run_labelling: frames/s, and the stage's ms/frame as the run itself reports them."""
    full = manifest_or_root(root)
    manifest = Manifest(full.root, full.rows.iloc[:frames].reset_index(drop=True), full.content_hash, full.meta)
    summary = run_labelling(manifest, out, make_backend("sgbm"), LabelConfig(),
                            LabelRunConfig(frames_per_shard=64, workers=workers, image_gzip=image_gzip, progress=False,
                                      score_per_shard=0))
    steps = {k: summary.seconds[k] / summary.frames * 1000 for k in STAGE}
    return {"frames_per_s": summary.frames / summary.wall_seconds, "stage_ms": sum(steps.values()),
            **{f"{k}_ms": v for k, v in steps.items()}}


def loader_rate(shard_dir: Path, frames: int) -> float:
    """Frames/s of training samples (decode, augmentation, tensors) in this process: the loader's
    work per frame, which DataLoader workers then run in parallel."""
    dataset = ShardDataset([shard_dir], "train", Augment(), seed=0)
    start = time.perf_counter()
    for i in range(frames):
        dataset[(i % len(dataset), 0)]
    return frames / (time.perf_counter() - start)


def measure(name: str, root: Path, frames: int, tmp: Path) -> dict:
    """Every number of one source, every encoding (the shared steps are measured once)."""
    shared, labelled = label_frames(root, frames)
    result = {"frames": len(labelled), "ms_per_frame": shared, "encodings": {}}
    for enc in ENCODINGS:
        shard_dir = tmp / f"{name}-{enc}"
        shard_dir.mkdir()
        steps = {**shared, **encode_and_write(labelled, enc, shard_dir)}
        stage = sum(steps[k] for k in STAGE)
        result["encodings"][enc] = {
            "image_gzip": ENCODINGS[enc],
            **{f"{k}_ms": steps[k] for k in ("encode", "encode_cpu", "write", "write_cpu")},
            "stage_ms": stage, "stage_cpu_ms": sum(steps[f"{k}_cpu"] for k in STAGE),
            "meets_target": stage < TARGET_MS,
            "bytes_per_frame": sizes(shard_dir / "shard-00000.h5", labelled),
            "loader_frames_per_s": loader_rate(shard_dir, 2 * len(labelled)),
        }
    default = ENCODINGS["stored"]
    result["runs"] = {f"workers_{w}": end_to_end(root, tmp / f"{name}-run-w{w}", frames, w, default) for w in (1, 2)}
    return result


def print_table(result: dict) -> None:
    cols = [(src, enc) for src in result["sources"] for enc in ENCODINGS]
    print(f"{'ms/frame':<34}" + "".join(f"{f'{s} {e}':>18}" for s, e in cols))

    def row(label: str, get) -> None:
        print(f"{label:<34}" + "".join(f"{get(result['sources'][s], result['sources'][s]['encodings'][e]):>18}"
                                       for s, e in cols))

    for step in ("read", "depth", "segment", "quadtree"):
        row(step, lambda s, e, step=step: f"{s['ms_per_frame'][step]:.1f}")
    for step in ("segment", "quadtree"):
        row(f"{step}, thread CPU", lambda s, e, step=step: f"{s['ms_per_frame'][step + '_cpu']:.1f}")
    for step in ("encode", "write"):
        row(step, lambda s, e, step=step: f"{e[step + '_ms']:.1f}")
        row(f"{step}, thread CPU", lambda s, e, step=step: f"{e[step + '_cpu_ms']:.1f}")
    row("segment+quadtree+encode+write", lambda s, e: f"{e['stage_ms']:.1f} {'met' if e['meets_target'] else 'NOT'}")
    row("  the same, thread CPU", lambda s, e: f"{e['stage_cpu_ms']:.1f}")
    def default_only(fmt):  # the whole runs use the default encoding
        return lambda s, e: fmt(s["runs"]) if e is s["encodings"]["stored"] else "-"

    row("run_labelling --workers 1: stage", default_only(lambda r: f"{r['workers_1']['stage_ms']:.1f}"))
    row("frames/s run, --workers 1 / 2", default_only(lambda r: f"{r['workers_1']['frames_per_s']:.2f} / "
                                                               f"{r['workers_2']['frames_per_s']:.2f}"))
    row("training samples/s (1 process)", lambda s, e: f"{e['loader_frames_per_s']:.1f}")
    for key in ("image_bytes", "label_bytes", "quadtree_bytes", "png_label_bytes"):
        row(f"KB/frame {key[:-6]}", lambda s, e, key=key: f"{e['bytes_per_frame'][key] / 1e3:.1f}")
    print(f"target < {TARGET_MS:.0f} ms; baseline = before (image gzip 1, map gzip 6), measured in this run")


def gt_truth_iou(root: Path, tmp: Path) -> dict[str, float]:
    """IoU per class of `--depth gt` labels against the renderer's truth (road mask; exact depth Z
    binned at the close/middle limits elsewhere), over the labelled pixels of every frame.  The
    config is the one `labels --depth gt` uses (its disparity tolerance on the road)."""
    config = LabelConfig(disparity_tolerance=BACKEND_SPECS["gt"].disparity_tolerance)
    out = tmp / "run-gt"
    run_labelling(manifest_or_root(root), out, make_backend("gt"), config, LabelRunConfig(progress=False))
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
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--frames", type=int, default=8, help="synthetic frames")
    parser.add_argument("--real-frames", type=int, default=20, help="real odometry frames (at most 20)")
    args = parser.parse_args()
    a = np.random.default_rng(0).random(352 * 1216, dtype=np.float32)
    start = time.perf_counter()
    for _ in range(50):
        a * a
    numpy_op_ms = (time.perf_counter() - start) / 50 * 1e3  # how loaded this machine is right now
    with tempfile.TemporaryDirectory() as name:
        tmp = Path(name)
        synth = tmp / "kitti"
        write_synth(synth, SynthConfig(frames=args.frames, layout="raw", width=1242, height=375, seed=0),
                    progress=False)
        real = real_root(tmp, args.real_frames)
        sources = {"real": measure("real", real, args.real_frames, tmp)} if real is not None else {}
        sources["synthetic"] = measure("synthetic", synth, args.frames, tmp)
        gt_iou = gt_truth_iou(synth, tmp)
    result = {"qseg_version": __version__, "size": "1216x352 (crop)", "reference_numpy_op_ms": numpy_op_ms,
              "target_ms": TARGET_MS, "baseline": "before", "sources": sources,
              "gt_labels_iou_vs_renderer": gt_iou, "gt_labels_min_iou": GT_MIN_IOU,
              "gt_labels_meet_min": min(gt_iou.values()) >= GT_MIN_IOU}
    print(f"reference: one float32 multiply on 1216x352 = {numpy_op_ms:.3f} ms on this machine now")
    print_table(result)
    print("--depth gt labels vs the renderer's truth, IoU: "
          + ", ".join(f"{k} {v:.3f}" for k, v in gt_iou.items())
          + f" (all >= {GT_MIN_IOU}: {'met' if result['gt_labels_meet_min'] else 'NOT met'})")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
