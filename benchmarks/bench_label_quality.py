"""Label quality on real frames: labels from a depth backend against labels from GT disparity.

For each real KITTI frame with GT in ../shared/realdata (KITTI 2015 000000, 000001, 000005; KITTI
2012 000000, 000070: `benchmarks/real_frames.py`) it labels the frame's root with `--depth gt` and
with each backend asked for (through the `qseg-pipeline`
CLI, so another checkout's executable can label with its own code: `--qseg PATH`), then scores the
backend's labels against the GT labels with `pipeline.shard_tools.compare` (this checkout): IoU per class on
the /label pixels and on the painted quadtree leaves, and coverage, per GT class, of the GT-labelled
pixels the backend gives any class, one row per frame (`pipeline.shard_tools.compare.frame_confusions`).  The GT labels only exist where the GT disparity does (LiDAR:
about a fifth of the pixels), so all of this is measured on GT-valid pixels.
Prints markdown tables and writes benchmarks/out/label_quality.json.  Usage:

    python benchmarks/bench_label_quality.py                     # sgbm
    python benchmarks/bench_label_quality.py --backend stereonet=CKPT --backend sgbm
    python benchmarks/bench_label_quality.py --qseg /other/.venv/bin/qseg-pipeline --backend fused=CKPT
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from labels.classes import CLASS_NAMES as CLASSES
from pipeline.shard_tools.compare import ClassAgreement, frame_confusions
from pipeline.shards.store import ShardReader, read_index

sys.path.insert(0, str(Path(__file__).resolve().parent))
from real_frames import KITTI_FRAMES, REALDATA  # noqa: E402

OUT = Path(__file__).resolve().parent / "out" / "label_quality.json"


def default_qseg() -> str:
    """The qseg-pipeline installed beside this interpreter (a venv's own), else the first on PATH:
    run as `.venv/bin/python` without activating, PATH may name another checkout's executable."""
    beside = Path(sys.executable).with_name("qseg-pipeline")
    return str(beside) if beside.exists() else shutil.which("qseg-pipeline") or "qseg-pipeline"


def label(qseg: str, root: Path, out: Path, depth: str, checkpoint: str | None) -> None:
    """One `qseg-pipeline labels` run (raises CalledProcessError with its output on failure)."""
    cmd = [qseg, "labels", str(root), "--out", str(out), "--depth", depth, "--no-progress", "--overwrite"]
    if checkpoint:
        cmd += ["--checkpoint", checkpoint]
    subprocess.run(cmd, check=True, capture_output=True, text=True)


def frame_agreement(a_dir: Path, b_dir: Path, frame_id: str) -> dict | None:
    """The agreement of one frame of run A against run B (`Agreement.to_dict()`'s keys but
    `frames`), or None when either run did not store it (a failed or dropped frame)."""
    def where(d: Path):
        for entry in read_index(d)["shards"]:
            with ShardReader(d / entry["file"]) as reader:
                if frame_id in reader.frame_ids:
                    return d / entry["file"], reader.frame_ids.index(frame_id)
        return None
    a, b = where(a_dir), where(b_dir)
    if a is None or b is None:
        return None
    with ShardReader(a[0]) as ra, ShardReader(b[0]) as rb:
        pixels, leaves = frame_confusions(ra, a[1], rb, b[1], frame_id)
    px = ClassAgreement(pixels).to_dict()
    return {**px, "leaves": ClassAgreement(leaves).to_dict()}


def pct(value: float) -> str:
    return "-" if value != value else f"{100 * value:.1f}"


def table(results: list[dict]) -> str:
    """Markdown: per frame and backend, three rows (IoU on pixels, IoU on leaves, coverage) by class."""
    lines = ["| frame | backend | measure (%) | " + " | ".join(CLASSES) + " | all |", "|---|---|---|" + "---|" * 5]
    for r in results:
        px, lv = r["agreement"], r["agreement"]["leaves"]
        rows = [("IoU, /label pixels", px["iou"], f"mIoU {pct(px['miou'])}"),
                ("IoU, painted leaves", lv["iou"], f"mIoU {pct(lv['miou'])}"),
                ("coverage of GT-labelled pixels", px["coverage_per_class"], pct(px["coverage"]))]
        for i, (measure, per_class, overall) in enumerate(rows):
            who = f"| {r['frame']} | {r['backend']} |" if i == 0 else "| | |"
            lines.append(f"{who} {measure} | " + " | ".join(pct(per_class[c]) for c in CLASSES) + f" | {overall} |")
    return "\n".join(lines)


def summary(results: list[dict]) -> str:
    """Markdown: one row per frame, the painted-leaf mIoU of each backend (the issue's headline figure)."""
    backends = list(dict.fromkeys(r["backend"] for r in results))
    by = {(r["frame"], r["backend"]): r["agreement"]["leaves"]["miou"] for r in results}
    lines = ["| frame | " + " | ".join(f"{b} leaf mIoU (%)" for b in backends) + " |", "|---|" + "---|" * len(backends)]
    for frame in dict.fromkeys(r["frame"] for r in results):
        lines.append(f"| {frame} | " + " | ".join(pct(by.get((frame, b), float("nan"))) for b in backends) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", action="append", default=None,
                        help="NAME or NAME=CHECKPOINT (repeatable; default: sgbm)")
    parser.add_argument("--qseg", default=default_qseg(),
                        help="the qseg-pipeline executable that labels (default: this environment's)")
    parser.add_argument("--work", default=None, help="keep the shard folders here (default: a temp dir)")
    args = parser.parse_args()
    backends = [(b.split("=", 1) + [None])[:2] for b in (args.backend or ["sgbm"])]
    work = Path(args.work or tempfile.mkdtemp(prefix="qseg-label-quality-"))
    results = []
    roots = sorted({folder for folder, _ in KITTI_FRAMES.values()})
    for folder in roots:  # one labelling run per root; 2015 000000 and 000001 share one
        root = REALDATA / folder
        if not root.is_dir():
            print(f"skipped {root}: not found")
            continue
        gt_dir = work / f"{folder}-gt"
        label(args.qseg, root, gt_dir, "gt", None)
        for backend, ckpt in backends:
            out = work / f"{folder}-{backend}"
            label(args.qseg, root, out, backend, ckpt)
            index = json.loads((out / "index.json").read_text())
            for name, (frame_folder, frame_id) in KITTI_FRAMES.items():
                if frame_folder != folder:
                    continue
                agreement = frame_agreement(out, gt_dir, frame_id)
                if agreement is None:
                    print(f"skipped {name} / {backend}: not in both runs (see {out}/failures.csv)")
                    continue
                results.append({"frame": name, "backend": backend, "checkpoint": ckpt, "qseg": args.qseg,
                                "agreement": agreement, "depth_scores": index.get("depth_scores"),
                                "depth_confidence": (index.get("depth_confidence") or {}).get("frames_confidence", {}).get(frame_id)})
    order = list(KITTI_FRAMES)
    results.sort(key=lambda r: (order.index(r["frame"]), r["backend"]))
    print("IoU (%) against the labels from GT disparity, on /label pixels and on painted quadtree leaves;")
    print("cov px: share of the GT-labelled pixels of that class the backend gives any class.\n")
    print(table(results))
    print("\n" + summary(results))
    OUT.parent.mkdir(parents=True, exist_ok=True)
    tmp = OUT.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"work": str(work), "results": results}, indent=1))
    os.replace(tmp, OUT)
    print(f"\nwrote {OUT} (shards in {work})")


if __name__ == "__main__":
    main()
