"""What each stage costs on a whole KITTI release: per 1,000 frames, peak memory, time to first output.

    python ../shared/tools/make_kitti_scale_root.py /work/scale-root      # once: 43,800 frames, hard links
    python benchmarks/bench_scale.py /work/scale-root --checkpoint runs/stereonet-real/stereonet.pt

Every stage runs as a user runs it (`qseg-pipeline ...` / `qseg-train ...` in a subprocess) and is
measured from outside (benchmarks/proc_tree.py): wall time, the peak RSS and PSS of its process
tree (main process + workers) and the time to its first output (first line printed, or the stage's
first product on disk: a shard, a train.csv row).

  whole-root stages, at each --sizes (1k, 10k and the full root by default; smaller roots are
      hard-linked samples of the root's drives, every date and so every image size included):
      manifest; and on shard sets of that many frames: index, stats, verify, fit start-up (a few
      steps), eval start-up (a few frames).  A size is skipped when the stage's cost per frame at
      the size below projects it past --max-stage-seconds.  The shard sets are made of the shards
      of one real labelling sample (sgbm), hard-linked under new names, so 43,800 frames cost no
      disk; their frames repeat (the root's frames repeat anyway).  The sample is the sgbm labels run
      with the most --workers, on 2 x --shard-frames frames.
  labels, sampled: --depths x --workers on --label-frames frames of the full root's manifest, taken
      as a Slurm array task takes its share (`--num-shards M --shard-index 0`, two shards).
  stereo training (stereo_training_rows): first step time and peak RSS on 20 frames and on the
      full root (`qseg-pipeline stereonet train MANIFEST --steps N`), with a timeout and an RSS cap.

Then a projection for the whole root (or --project-frames) on one 2-core machine and on a 16-task
Slurm array (--array-tasks).  The table is printed; everything is written to --json
(benchmarks/out/scale.json).  The machine may be shared: the load average is recorded per row.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from proc_tree import Measured, measure  # noqa: E402

RAW_DATE = re.compile(r"^\d{4}_\d{2}_\d{2}$")
RAW_DRIVE = re.compile(r"^\d{4}_\d{2}_\d{2}_drive_\d{4}_sync$")
SHARD_STAGES = ("index", "stats", "verify", "fit", "eval")
ALL_STAGES = ("manifest", "labels", *SHARD_STAGES, "stereo-train")


# -- the KITTI raw root and samples of it -------------------------------------------------------

def raw_frames(root: Path) -> list[tuple[str, str, str]]:
    """(date, drive, frame file name) of every left frame of a raw root, drive by drive."""
    out = []
    for date in sorted(p for p in root.iterdir() if p.is_dir() and RAW_DATE.match(p.name)):
        for drive in sorted(p for p in date.iterdir() if p.is_dir() and RAW_DRIVE.match(p.name)):
            names = sorted(os.listdir(drive / "image_02" / "data"))
            out += [(date.name, drive.name, n) for n in names]
    if not out:
        raise SystemExit(f"{root}: no KITTI raw drives (<date>/<date>_drive_NNNN_sync/image_02/data); "
                         "bench_scale needs a raw root, e.g. from make_kitti_scale_root.py")
    return out


def sample_root(root: Path, frames: list[tuple[str, str, str]], n: int, dest: Path) -> Path:
    """A raw root of `n` frames hard-linked from `root`: the first frames of every drive in turn
    (so every date, and with it every image size, is in it)."""
    by_drive: dict[tuple[str, str], list[str]] = {}
    for date, drive, name in frames:
        by_drive.setdefault((date, drive), []).append(name)
    per_drive = math.ceil(n / len(by_drive))
    picked = [(d, v, name) for (d, v), names in by_drive.items() for name in names[:per_drive]][:n]
    for date in {d for d, _, _ in picked}:
        (dest / date).mkdir(parents=True, exist_ok=True)
        shutil.copy(root / date / "calib_cam_to_cam.txt", dest / date / "calib_cam_to_cam.txt")
    for date, drive, name in picked:
        for cam in ("image_02", "image_03"):
            src = root / date / drive / cam / "data" / name
            dst = dest / date / drive / cam / "data" / name
            dst.parent.mkdir(parents=True, exist_ok=True)
            os.link(src, dst)
    return dest


def replicate_shards(sample: Path, n_frames: int, dest: Path) -> int:
    """A shard directory of about `n_frames` frames made of hard links to the sample run's shards,
    with an index part listing them (the `index` stage then merges it); returns its frame count."""
    part_path = next(sample.glob("index-*-of-*.json"))
    part = json.loads(part_path.read_text())
    sources = sorted(part["shards"], key=lambda s: s["file"])
    per = min(s["frames"] for s in sources)
    count = max(1, math.ceil(n_frames / per))
    dest.mkdir(parents=True)
    shards = []
    for i in range(count):
        src = sources[i % len(sources)]
        name = f"shard-{i:05d}.h5"
        os.link(sample / src["file"], dest / name)
        shards.append({**src, "file": name})
    part.update(shards=shards, num_groups=count, num_shards=1, shard_index=0, groups=list(range(count)),
                failures=[], skipped=[])
    (dest / "index-0-of-1.json").write_text(json.dumps(part, indent=1, sort_keys=True) + "\n")
    return sum(s["frames"] for s in shards)


# -- running stages ---------------------------------------------------------------------------

def _env(threads: int) -> dict:
    repo = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([repo, os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    if threads:
        env["OMP_NUM_THREADS"] = str(threads)
    return env


def _cli(module: str, *args) -> list[str]:
    return [sys.executable, "-m", module, *map(str, args)]


def _row(stage: str, frames: int, m: Measured, **extra) -> dict:
    ok = m.rc == 0 and not m.killed
    first = [t for t in (m.first_output_s, m.first_file_s) if t is not None]
    return {"stage": stage, "frames": frames, "ok": ok, "wall_s": round(m.wall_s, 3),
            "s_per_1000": round(m.wall_s / max(frames, 1) * 1000, 2) if ok else None,
            "peak_rss_mb": round(m.peak_rss_mb, 1), "peak_pss_mb": round(m.peak_pss_mb, 1),
            "first_output_s": round(min(first), 3) if first else None, "killed": m.killed,
            "load_avg": round(os.getloadavg()[0], 2), **extra,
            **({} if ok else {"error": m.output.strip().splitlines()[-1:] or [f"rc {m.rc}"]})}


def run_manifest(root: Path, out_csv: Path, frames: int, env: dict, timeout: float) -> dict:
    m = measure(_cli("pipeline.cli", "manifest", root, "-o", out_csv), env, timeout)
    return _row("manifest", frames, m)


def run_labels(manifest: Path, total: int, out: Path, depth: str, workers: int, frames: int,
               checkpoint: str | None, env: dict, timeout: float) -> dict:
    """`labels` on `frames` frames of the manifest: two shards of frames/2, as Slurm task 0 of M."""
    per = max(1, frames // 2)
    num_groups = math.ceil(total / per)
    tasks = max(1, math.ceil(num_groups / 2))  # task 0 gets groups 0 and `tasks`
    args = ["labels", manifest, "--out", out, "--depth", depth, "--workers", workers, "--no-progress", "--json",
            "--frames-per-shard", per, "--num-shards", tasks, "--shard-index", 0]
    if depth in ("stereonet", "fused"):
        args += ["--checkpoint", checkpoint]
    m = measure(_cli("pipeline.cli", *args), env, timeout, watch=(out, "shard-*.h5"))
    summary = _last_json(m.output)
    done = int(summary.get("frames", 0)) if summary else 0
    row = _row(f"labels {depth} w{workers}", done, m, depth=depth, workers=workers)
    if summary and done:
        row["frames_per_s"] = round(done / summary["wall_seconds"], 3)  # the run itself, without start-up
        row["ms_per_frame_steps"] = {k: round(v / done * 1000, 1) for k, v in summary.get("step_seconds", {}).items()}
        row["s_per_1000"] = round(summary["wall_seconds"] / done * 1000, 1)
    return row


def run_shard_stage(stage: str, shards: Path, frames: int, work: Path, env: dict, timeout: float,
                    fit_steps: int, eval_frames: int) -> dict:
    if stage == "index":
        m = measure(_cli("pipeline.cli", "index", shards), env, timeout)
    elif stage == "stats":
        m = measure(_cli("pipeline.cli", "stats", shards, "--json"), env, timeout)
    elif stage == "verify":
        m = measure(_cli("pipeline.cli", "verify", shards, "--json"), env, timeout)
    elif stage == "fit":
        out = work / f"fit-{frames}"
        shutil.rmtree(out, ignore_errors=True)
        m = measure(_cli("train.cli", "fit", "--out", out, "--no-progress", *_fit_sets(shards, fit_steps)),
                    env, timeout, watch=(out, "train.csv"))
    else:  # eval of the fit run at the same size
        ckpt = work / f"fit-{frames}" / "last.pt"
        m = measure(_cli("train.cli", "eval", ckpt, "--shards", shards, "--split", "train", "--device", "cpu",
                         "--max-frames", eval_frames, "--batch-size", 2, "--json"), env, timeout)
    if stage in ("index", "stats", "verify"):  # these touch every frame (index: every shard)
        return _row(stage, frames, m)
    # fit and eval start-up read the index and a few frames: a fixed cost, not one per frame
    return {**_row(f"{stage} start-up", frames, m), "s_per_1000": None}


def _fit_sets(shards: Path, steps: int) -> list[str]:
    sets = {"data.shards": shards, "data.val_split": "train", "data.batch_size": 2, "data.num_workers": 1,
            "data.max_frames": 0, "model.encoder": "resnet18", "run.max_steps": steps, "run.log_every": 1,
            "run.val_max_batches": 1, "run.device": "cpu", "run.amp": "false", "run.threads": 1}
    return [a for k, v in sets.items() for a in ("--set", f"{k}={v}")]


def stereo_training_rows(manifest_small: Path, manifest_full: Path, work: Path, steps: int, env: dict,
                         timeout: float, rss_cap_mb: float, extra_args: tuple[str, ...] = ()) -> list[dict]:
    """First step time and peak RSS of `stereonet train` on a small manifest and on the full one.

    Runs `qseg-pipeline stereonet train MANIFEST --out TMP --steps N --split all`; the first step is
    the first row of OUT/loss.csv (log_every 1).  A run that holds more than `rss_cap_mb` or takes
    more than `timeout` s is stopped and reported as such (a trainer that loads the whole split
    before step 1 does both on 43,800 frames)."""
    rows = []
    for name, manifest in (("small", manifest_small), ("full", manifest_full)):
        out = work / f"stereo-train-{name}"
        shutil.rmtree(out, ignore_errors=True)
        frames = _manifest_frames(manifest)
        args = ["stereonet", "train", manifest, "--out", out, "--steps", steps, "--split", "all", "--no-progress",
                "--threads", 1, "--set", "train.log_every=1", *extra_args]
        m = measure(_cli("pipeline.cli", *args), env, timeout, rss_cap_mb=rss_cap_mb,
                    probe=lambda out=out: _csv_rows(out / "loss.csv") >= 1)
        rows.append(_row(f"stereo train ({name})", frames, m, steps=steps,
                         first_step_s=None if m.probe_s is None else round(m.probe_s, 2)))
    return rows


# -- helpers ----------------------------------------------------------------------------------

def _last_json(text: str) -> dict | None:
    start = text.rfind("\n{")
    start = 0 if text.startswith("{") and start < 0 else start + 1
    try:
        return json.loads(text[start:])
    except (ValueError, TypeError):
        return None


def _manifest_frames(path: Path) -> int:
    with open(path) as f:
        return sum(1 for _ in f) - 1


def _csv_rows(path: Path) -> int:
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except OSError:
        return 0


def _sizes(text: str, full: int) -> list[int]:
    out = sorted({full if s.strip() == "full" else min(full, int(s)) for s in text.split(",") if s.strip()})
    if not out:
        raise SystemExit("--sizes: give at least one size, e.g. 1000,10000,full")
    return out


def _too_slow(rows: list[dict], stage: str, frames: int, limit: float) -> str:
    """Why `stage` is not run at `frames` (its last cost per frame projects past `limit` s), or ''."""
    done = [r for r in rows if r["stage"].startswith(stage) and r["ok"] and r["frames"]]
    if not done:
        return ""
    projected = done[-1]["wall_s"] / done[-1]["frames"] * frames
    return f"projected {projected:.0f} s > --max-stage-seconds {limit:.0f}" if projected > limit else ""


# -- projection and table ---------------------------------------------------------------------

def projection(rows: list[dict], frames: int, tasks: int) -> dict:
    """Hours for `frames` frames: per labelling backend, one 2-core machine (the best of --workers,
    plus manifest, index, stats and verify at their cost per frame) and a `tasks`-task Slurm array
    (each task one 2-core machine labelling frames / tasks; manifest, index, stats, verify once)."""
    def per_frame(stage: str) -> float | None:
        done = [r for r in rows if r["stage"] == stage and r["ok"] and r["frames"]]
        return done[-1]["wall_s"] / done[-1]["frames"] if done else None

    fixed = {s: per_frame(s) for s in ("manifest", "index", "stats", "verify")}
    fixed_s = sum(v * frames for v in fixed.values() if v is not None)
    out = {"frames": frames, "array_tasks": tasks, "fixed_stages_s": round(fixed_s, 1),
           "fixed_stages_measured": [k for k, v in fixed.items() if v is not None], "labels": {}}
    for depth in sorted({r["depth"] for r in rows if "depth" in r}):
        best = max((r for r in rows if r.get("depth") == depth and r.get("frames_per_s")),
                   key=lambda r: r["frames_per_s"], default=None)
        if best is None:
            continue
        label_s = frames / best["frames_per_s"]
        out["labels"][depth] = {
            "frames_per_s": best["frames_per_s"], "workers": best["workers"],
            "one_machine_s": round(label_s + fixed_s, 1), "array_s": round(label_s / tasks + fixed_s, 1),
            "one_machine_h": round((label_s + fixed_s) / 3600, 2),
            "array_h": round((label_s / tasks + fixed_s) / 3600, 2),
            "array_cpu_h": round(label_s * 2 / 3600, 1),
        }
    return out


def print_table(rows: list[dict], proj: dict) -> None:
    print(f"{'stage':24s} {'frames':>7s} {'wall s':>8s} {'s/1000':>9s} {'peak RSS MB':>11s} {'PSS MB':>8s} "
          f"{'first out s':>11s} {'load':>5s}  note")
    for r in rows:
        s1000 = f"{r['s_per_1000']:9.1f}" if r.get("s_per_1000") is not None else f"{'-':>9s}"
        first = f"{r['first_output_s']:11.2f}" if r.get("first_output_s") is not None else f"{'-':>11s}"
        note = r.get("killed") or (" ".join(r.get("error", [])) if not r["ok"] else "")
        if r.get("first_step_s") is not None:
            note = f"first step at {r['first_step_s']:.1f} s " + note
        if r.get("skipped"):
            note = r["skipped"]
        wall = f"{r['wall_s']:8.1f}" if r.get("wall_s") is not None else f"{'-':>8s}"
        print(f"{r['stage']:24s} {r['frames']:7d} {wall} {s1000} {r['peak_rss_mb']:11.0f} {r['peak_pss_mb']:8.0f} "
              f"{first} {r['load_avg']:5.1f}  {note}")
    print(f"\nprojection for {proj['frames']} frames (manifest+index+stats+verify: {proj['fixed_stages_s']:.0f} s):")
    for depth, p in proj["labels"].items():
        print(f"  labels --depth {depth:9s} {p['frames_per_s']:.2f} frames/s (--workers {p['workers']}): one "
              f"2-core machine {p['one_machine_h']:.1f} h; {proj['array_tasks']}-task Slurm array "
              f"{p['array_h']:.2f} h wall, {p['array_cpu_h']:.0f} core-h")


# -- main -------------------------------------------------------------------------------------

def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("root", type=Path, help="a KITTI raw root (make_kitti_scale_root.py)")
    ap.add_argument("--sizes", default="1000,10000,full", help="frame counts for the whole-root stages")
    ap.add_argument("--stages", default=",".join(ALL_STAGES), help=f"any of {','.join(ALL_STAGES)}")
    ap.add_argument("--depths", default="sgbm,stereonet,fused")
    ap.add_argument("--workers", default="1,2")
    ap.add_argument("--label-frames", type=int, default=16, help="frames per labels sample (two shards)")
    ap.add_argument("--shard-frames", type=int, default=64,
                    help="frames per shard of the sgbm sample the shard sets are made of")
    ap.add_argument("--checkpoint", help="stereonet checkpoint for --depth stereonet|fused")
    ap.add_argument("--fit-steps", type=int, default=2)
    ap.add_argument("--eval-frames", type=int, default=4)
    ap.add_argument("--train-steps", type=int, default=3)
    ap.add_argument("--train-args", default="", help="extra `stereonet train` arguments, space separated")
    ap.add_argument("--rss-cap-mb", type=float, default=6000.0, help="stop a stereo training run above this")
    ap.add_argument("--timeout", type=float, default=600.0, help="s per command")
    ap.add_argument("--max-stage-seconds", type=float, default=300.0)
    ap.add_argument("--project-frames", type=int, default=0, help="0: the root's frame count")
    ap.add_argument("--array-tasks", type=int, default=16)
    ap.add_argument("--threads", type=int, default=1, help="OMP_NUM_THREADS of every command (0: unset)")
    ap.add_argument("--work", type=Path, help="scratch folder (default: a temporary one, removed)")
    ap.add_argument("--json", type=Path, default=Path(__file__).resolve().parent / "out" / "scale.json")
    args = ap.parse_args(argv)
    stages = set(args.stages.split(","))
    unknown = stages - set(ALL_STAGES)
    if unknown:
        raise SystemExit(f"--stages: unknown {sorted(unknown)}; choose from {','.join(ALL_STAGES)}")
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-scale-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        return _run(args, stages, work)
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)


def _run(args, stages: set[str], work: Path) -> dict:
    env = _env(args.threads)
    frames = raw_frames(args.root)
    sizes = _sizes(args.sizes, len(frames))
    rows: list[dict] = []
    manifests: dict[int, Path] = {}
    for n in sizes:  # manifest at every size; the full root's is needed by labels and training
        manifests[n] = work / f"manifest-{n}.csv"
        if "manifest" not in stages and manifests[n].is_file():
            continue  # a --work folder of an earlier run: its manifests are reused when not measured
        sub = work / f"root-{n}"
        root = args.root if n == len(frames) else (sub if sub.is_dir() else sample_root(args.root, frames, n, sub))
        if "manifest" in stages or n == len(frames):
            rows.append(run_manifest(root, manifests[n], n, env, args.timeout))
    full = manifests[len(frames)]
    if not full.is_file():
        raise SystemExit(f"manifest of {args.root} failed: {rows[-1].get('error')}")
    worker_counts = [int(w) for w in args.workers.split(",") if w]
    label_runs = [(d, w) for d in args.depths.split(",") if d for w in worker_counts]
    sampler = ("sgbm", max(worker_counts))  # its shards make the shard sets
    if any(s in stages for s in SHARD_STAGES) and sampler not in label_runs:
        label_runs.append(sampler)
    sample = None
    for depth, workers in label_runs:
        if depth in ("stereonet", "fused") and not args.checkpoint:
            continue
        per_run = args.shard_frames * 2 if (depth, workers) == sampler else args.label_frames
        out = work / f"labels-{depth}-w{workers}"
        shutil.rmtree(out, ignore_errors=True)
        row = run_labels(full, len(frames), out, depth, workers, per_run, args.checkpoint, env, args.timeout)
        if "labels" in stages or (depth, workers) == sampler:
            rows.append(row)
        if (depth, workers) == sampler and row["ok"]:
            sample = out
    if sample is not None:
        for n in sizes:
            shards = work / f"shards-{n}"
            shutil.rmtree(shards, ignore_errors=True)
            have = replicate_shards(sample, n, shards)
            for stage in SHARD_STAGES:
                if stage not in stages:
                    continue
                why = _too_slow(rows, stage, have, args.max_stage_seconds) if stage in ("stats", "verify") else ""
                if why:
                    rows.append({"stage": stage, "frames": have, "ok": False, "skipped": why, "wall_s": None,
                                 "s_per_1000": None, "peak_rss_mb": 0, "peak_pss_mb": 0, "first_output_s": None,
                                 "load_avg": round(os.getloadavg()[0], 2)})
                    continue
                rows.append(run_shard_stage(stage, shards, have, work, env, args.timeout, args.fit_steps,
                                            args.eval_frames))
    if "stereo-train" in stages:
        small = _small_manifest(args.root, frames, work, env, args.timeout)
        rows += stereo_training_rows(small, full, work, args.train_steps, env, args.timeout, args.rss_cap_mb,
                                     tuple(args.train_args.split()))
    proj = projection(rows, args.project_frames or len(frames), args.array_tasks)
    print_table(rows, proj)
    doc = {"root": str(args.root), "root_frames": len(frames), "cpu_count": os.cpu_count(),
           "threads": args.threads, "rows": rows, "projection": proj,
           "time": time.strftime("%Y-%m-%d %H:%M:%S"), "load_avg_end": os.getloadavg()}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(doc, indent=1) + "\n")
    print(f"wrote {args.json}")
    return doc


def _small_manifest(root: Path, frames: list, work: Path, env: dict, timeout: float) -> Path:
    """The manifest of a 20-frame sample root (the stereo training's small case)."""
    path = work / "manifest-train-20.csv"
    sub = work / "root-train-20"
    if not sub.is_dir():
        sample_root(root, frames, min(20, len(frames)), sub)
    row = run_manifest(sub, path, 20, env, timeout)
    if not row["ok"]:
        raise SystemExit(f"manifest of the 20-frame sample failed: {row.get('error')}")
    return path


if __name__ == "__main__":
    main()
