"""The ground class against KITTI's human road labels, on the four real frames that have them.

KITTI 2015 000000, 000001, 000002 have human semantic maps, 000005 a road mask
(../shared/realdata/kitti2015-semantics-CaioChaves).  Each frame becomes a one-frame KITTI root
(hard links, `bench_default_labels.frame_root`), is labelled afresh (the run folder is deleted
first: a changed road model with an unchanged config would otherwise resume the old shards) with

    qseg-pipeline labels ROOT --out WORK/<depth>-<id> --depth gt
    qseg-pipeline labels ROOT --out WORK/<depth>-<id> --depth fused --checkpoint <shipped network>

(the shipped network as it is, i.e. `make labels ... ADAPT_STEPS=0`; the four frames' depth
confidence is above make's MIN_CONFIDENCE), and scored with `pipeline.shard_tools.ground_score`
(what `qseg-pipeline ground-score` prints): ground IoU against road + parking, road recall, ground
precision, sidewalk / terrain labelled ground, on the painted quadtree leaves and on /label.
Prints the tables and issue 30's acceptance lines; writes benchmarks/out/ground_score.json.
The human labels only score: nothing here trains or tunes on them.

    python benchmarks/bench_ground_score.py [--work DIR] [--depths gt,fused] [--checkpoint F.pt]
        [--no-relabel] [--plot-dir DIR]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_default_labels import frame_root  # noqa: E402
from real_frames import KITTI_FRAMES, REALDATA  # noqa: E402

from pipeline.base.draw import save_png  # noqa: E402
from pipeline.base.io_utils import atomic_write_text  # noqa: E402
from pipeline.shard_tools.ground_score import RunGroundScore, render_plot, score_runs  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
SEMANTICS = REALDATA / "kitti2015-semantics-CaioChaves"
SHIPPED = REPO / "pipeline" / "weights" / "stereonet-kitti.pt"
OUT = REPO / "benchmarks" / "out" / "ground_score.json"
FRAMES = ("KITTI 2015 000000", "KITTI 2015 000001", "KITTI 2015 000002", "KITTI 2015 000005")
# Issue 30's acceptance on the painted leaves: (depth, score, bound, kind).
TARGETS = (("fused", "mean ground IoU (semantic maps)", 0.90, "min"),
           ("fused", "lowest ground IoU (semantic maps)", 0.85, "min"),
           ("gt", "mean ground IoU (semantic maps)", 0.92, "min"),
           ("fused", "road recall 000005", 0.95, "min"),
           ("fused", "highest sidewalk as ground", 0.15, "max"),
           ("gt", "highest sidewalk as ground", 0.10, "max"))


def label(root: Path, out: Path, depth: str, checkpoint: Path) -> None:
    shutil.rmtree(out, ignore_errors=True)
    cmd = ["qseg-pipeline", "labels", str(root), "--out", str(out), "--depth", depth, "--no-progress"]
    if depth in ("fused", "stereonet"):
        cmd += ["--checkpoint", str(checkpoint)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    if proc.returncode:
        raise SystemExit(f"failed: {' '.join(cmd)}\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}")


def frame_number(name: str) -> str:
    """"KITTI 2015 000005" -> "000005" (the id in its root's file names)."""
    return KITTI_FRAMES[name][1].rsplit("_", 1)[1]


def finite_or_none(value: float) -> float | None:
    return None if value != value else value


def headline(result: RunGroundScore) -> dict[str, float]:
    """The numbers the targets name, on the painted leaves."""
    sem = [f.leaves for f in result.frames if not f.leaves.road_only]
    mask = [f.leaves for f in result.frames if f.frame_id.endswith("000005")]
    walks = [c.sidewalk_share for c in sem if c.sidewalk_share == c.sidewalk_share]
    nan = float("nan")
    return {"mean ground IoU (semantic maps)": result.mean("leaves")["iou"],
            "lowest ground IoU (semantic maps)": min((c.iou for c in sem), default=nan),
            "road recall 000005": mask[0].recall if mask else nan,
            "highest sidewalk as ground": max(walks, default=nan)}


def table(result: RunGroundScore, view: str) -> str:
    num = lambda v, flag=False: "-" if v != v else f"{v:.3f}" + ("*" if flag else "")  # noqa: E731
    pct = lambda v: "-" if v != v else f"{100 * v:.1f} %"  # noqa: E731
    lines = ["| frame | reference | ground IoU | road recall | precision | sidewalk as ground | terrain as ground "
             "| left out |", "|---|---|---|---|---|---|---|---|"]
    rows = [(f.frame_id.rsplit("_", 1)[1], f.human.kind, getattr(f, view).scores(), getattr(f, view).road_only)
            for f in result.frames] + [("mean", "", result.mean(view), False)]
    for name, kind, s, flag in rows:
        lines.append(f"| {name} | {kind} | {num(s['iou'], flag)} | {num(s['recall'])} | {num(s['precision'], flag)} "
                     f"| {pct(s['sidewalk_as_ground'])} | {pct(s['terrain_as_ground'])} | {pct(s['ignored_share'])} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", default=None, help="keep roots and runs here (default: a temp dir)")
    parser.add_argument("--depths", default="gt,fused", help="comma-separated depth backends (default gt,fused)")
    parser.add_argument("--checkpoint", default=str(SHIPPED), help="stereonet checkpoint of fused (default: shipped)")
    parser.add_argument("--no-relabel", action="store_true", help="score the runs already in --work")
    parser.add_argument("--plot-dir", default=None, help="also draw <depth>.png per depth here")
    parser.add_argument("--out", default=str(OUT))
    args = parser.parse_args()
    if not SEMANTICS.is_dir():
        raise SystemExit(f"{SEMANTICS}: not found (see ../shared/realdata/README.md)")
    work = Path(args.work or tempfile.mkdtemp(prefix="qseg-ground-score-"))
    depths = [d.strip() for d in args.depths.split(",") if d.strip()]
    doc = {"work": str(work), "checkpoint": args.checkpoint, "semantics": str(SEMANTICS), "depths": {}}
    for depth in depths:
        runs = []
        for name in FRAMES:
            number = frame_number(name)
            out = work / "runs" / f"{depth}-{number}"
            if not args.no_relabel:
                root = frame_root(REALDATA / KITTI_FRAMES[name][0], number, work / "roots" / number)
                label(root, out, depth, Path(args.checkpoint))
            runs.append(out)
        result = score_runs(runs, SEMANTICS)
        numbers = headline(result)
        print(f"\n## --depth {depth}: painted quadtree leaves\n\n{table(result, 'leaves')}")
        print(f"\n## --depth {depth}: /label pixels\n\n{table(result, 'pixels')}")
        doc["depths"][depth] = {**result.to_dict(),
                                "headline_leaves": {k: finite_or_none(v) for k, v in numbers.items()}}
        if args.plot_dir:
            Path(args.plot_dir).mkdir(parents=True, exist_ok=True)
            save_png(Path(args.plot_dir) / f"{depth}.png", render_plot(result))
    print("\n* against a road mask (parking counts against it): not in the mean.\n\nissue 30 acceptance (leaves):")
    doc["acceptance"] = []
    for depth, key, bound, kind in TARGETS:
        if depth not in doc["depths"]:
            continue
        value = doc["depths"][depth]["headline_leaves"][key]
        ok = value is not None and (value >= bound if kind == "min" else value <= bound)
        doc["acceptance"].append({"depth": depth, "score": key, "value": value, "bound": bound, "kind": kind, "met": ok})
        print(f"  {depth:>5} {key}: {'-' if value is None else f'{value:.3f}'} ({'>=' if kind == 'min' else '<='} {bound}) "
              f"{'met' if ok else 'NOT met'}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(doc, indent=1, allow_nan=False, default=str) + "\n")
    print(f"\nwrote {out} (work in {work})")


if __name__ == "__main__":
    main()
