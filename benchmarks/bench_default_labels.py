"""The default labelling path on each real KITTI frame with GT: what `make labels KITTI_ROOT=<root>` gives.

Each of the six real KITTI GT frames in ../shared/realdata becomes a one-frame KITTI root (hard links),
and that root goes through the README's headline command exactly as a user's would:

    make labels KITTI_ROOT=<frame root> OUT=<work>/fused ADAPT_STEPS=N     # DEPTH=fused, the default
    make labels KITTI_ROOT=<frame root> OUT=<work>/gt DEPTH=gt             # the reference

i.e. the shipped network adapted for N steps to the root's own pair without labels (SGBM proxies;
N = 0 uses the shipped network as it is), then fused depth, then labels.  Scores per frame: D1-all
of the adapted network alone and of the fused depth (`stereonet eval`; pixels filled KITTI-style),
and IoU per class on the painted quadtree leaves against the GT-depth labels (`pipeline.shard_tools.compare`).
The GT only scores: nothing here trains on it.  Prints a markdown table, writes
benchmarks/out/default_labels.json.

    python benchmarks/bench_default_labels.py [--adapt-steps 100] [--work DIR] [--frames 2015-000005,...]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import tempfile
from pathlib import Path

from labels.classes import CLASS_NAMES
from pipeline.shard_tools.compare import compare_label_dirs
from pipeline.shards.store import read_index

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "realdata"
FRAMES = {  # name -> (folder, frame id)
    "KITTI 2015 000000": ("kitti2015-000000-000001-PracticalDeepStereo", "000000"),
    "KITTI 2015 000001": ("kitti2015-000000-000001-PracticalDeepStereo", "000001"),
    "KITTI 2015 000002": ("kitti2015-000002-SegStereo", "000002"),
    "KITTI 2015 000005": ("kitti2015-huyaoyu-Tutorial2020_Stereo", "000005"),
    "KITTI 2012 000000": ("kitti2012-000000-PracticalDeepStereo", "000000"),
    "KITTI 2012 000070": ("kitti2012-000070-rob501", "000070"),
}
OUT = REPO / "benchmarks" / "out" / "default_labels.json"


def frame_root(src: Path, frame: str, dst: Path) -> Path:
    """A KITTI stereo root holding only `frame`: hard links of src/training/*/<frame>*."""
    for path in sorted((src / "training").rglob(f"{frame}*")):
        if path.is_file():
            target = dst / path.relative_to(src)
            target.parent.mkdir(parents=True, exist_ok=True)
            if not target.exists():
                os.link(path, target)
    return dst


def frame_tag(name: str) -> str:
    """The work folder's sub-folder of frame `name` ("KITTI 2015 000000" -> "kitti-2015-000000")."""
    return name.lower().replace(" ", "-")


def run_checkpoint(run_dir: Path) -> Path:
    """The stereonet checkpoint a labelling run in `run_dir` used (the fused backend records its
    network under "stereonet", the stereonet backend at the top)."""
    depth = read_index(run_dir)["config"]["depth"]
    return Path(depth.get("stereonet", depth)["checkpoint"])


def run(cmd: list[str]) -> str:
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    if proc.returncode:
        raise SystemExit(f"failed: {' '.join(cmd)}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")
    return proc.stdout


def d1(root: Path, backend: str, checkpoint: Path) -> float:
    out = run(["qseg-pipeline", "stereonet", "eval", str(root), "--backend", backend, "--checkpoint", str(checkpoint),
               "--json", "--no-progress"])
    return float(json.loads(out)["summary"]["d1_all"])


def score_frame(name: str, work: Path, adapt_steps: int, make_args: list[str]) -> dict:
    folder, frame = FRAMES[name]
    tag = frame_tag(name)
    root = frame_root(REAL / folder, frame, work / tag / "root")
    fused, gt = work / tag / "fused", work / tag / "gt"
    run(["make", "--no-print-directory", "labels", f"KITTI_ROOT={root}", f"OUT={fused}", f"ADAPT_STEPS={adapt_steps}",
         "LABELS_ARGS=--no-progress --overwrite", *make_args])
    run(["make", "--no-print-directory", "labels", f"KITTI_ROOT={root}", f"OUT={gt}", "DEPTH=gt",
         "LABELS_ARGS=--no-progress --overwrite"])
    ckpt = run_checkpoint(fused)
    agreement = compare_label_dirs(fused, gt).to_dict()["leaves"]
    return {"frame": name, "adapt_steps": adapt_steps, "checkpoint": str(ckpt),
            "d1_network": d1(root, "stereonet", ckpt), "d1_fused": d1(root, "fused", ckpt),
            "leaf_iou": agreement["iou"], "leaf_miou": agreement["miou"]}


def table(rows: list[dict]) -> str:
    pct = lambda v: "-" if v != v else f"{100 * v:.1f}"  # noqa: E731
    head = "| frame | adapt steps | D1-all network | D1-all fused | " + " | ".join(f"leaf IoU {c}" for c in CLASS_NAMES)
    lines = [head + " | leaf mIoU |", "|---|---|---|---|" + "---|" * (len(CLASS_NAMES) + 1)]
    for r in rows:
        lines.append(f"| {r['frame']} | {r['adapt_steps']} | {pct(r['d1_network'])} | {pct(r['d1_fused'])} | "
                     + " | ".join(pct(r["leaf_iou"][c]) for c in CLASS_NAMES) + f" | {pct(r['leaf_miou'])} |")
    if rows:
        mean = lambda k: sum(r[k] for r in rows) / len(rows)  # noqa: E731
        lines.append(f"| mean | | {pct(mean('d1_network'))} | {pct(mean('d1_fused'))} | "
                     + " | ".join("" for _ in CLASS_NAMES) + f" | {pct(mean('leaf_miou'))} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--adapt-steps", type=int, default=None, help="ADAPT_STEPS (default: the Makefile's)")
    parser.add_argument("--frames", default=",".join(FRAMES), help="comma-separated frame names (default: all six)")
    parser.add_argument("--work", default=None, help="keep roots, adaptations and shards here (default: a temp dir)")
    parser.add_argument("--make-arg", action="append", default=[], help="extra make VAR=VALUE (e.g. SHIPPED_CKPT=...)")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    work = Path(args.work or tempfile.mkdtemp(prefix="qseg-default-labels-"))
    steps = args.adapt_steps
    if steps is None:
        steps = int(run(["make", "--no-print-directory", "-s", "print-ADAPT_STEPS"]).strip())
    rows = [score_frame(name.strip(), work, steps, args.make_arg) for name in args.frames.split(",")]
    print(table(rows))
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(f".{os.getpid()}.tmp")
    tmp.write_text(json.dumps({"work": str(work), "adapt_steps": steps, "rows": rows}, indent=1))
    os.replace(tmp, out)
    print(f"\nwrote {out} (work in {work})")


if __name__ == "__main__":
    main()
