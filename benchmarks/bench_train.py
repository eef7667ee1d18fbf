"""Acceptance benchmark of the trainer: sparse vs dense ResNet-18 on synthetic `--depth gt` shards.

    flock /tmp/qseg-heavy.lock python benchmarks/bench_train.py            # ~20 min on a 2-core CPU
    python benchmarks/bench_train.py --frames 40 --steps 10                 # a quick smoke run

1. Data: `qseg-pipeline synth` (FRAMES frames at SIZE) and `qseg-pipeline labels --depth gt`, reused
   when DATA already holds them.
2. Loader alone: frames/s of the training DataLoader (augmentation on) with 0 and N workers.
3. Training: `train.trainer.fit` for sparse and dense ResNet-18, the same STEPS and batch size; the
   pure step rate comes from the per-step times in train.csv (validation excluded).
4. Evaluation: Table I (IoU, mIoU) and Table III (level distribution) of both final checkpoints,
   predicted structure, on the test split; Table IV cost.
Targets (issue 7): sparse mIoU >= 95 % of dense mIoU; loader frames/s >= 5x the training frames/s.
Writes benchmarks/out/train.json and prints markdown tables.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import torch
from torch.utils.data import DataLoader

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline import __version__  # noqa: E402
from pipeline.io_utils import atomic_write_text  # noqa: E402
from train.data import Augment, ShardDataset, collate  # noqa: E402
from train.evaluate import EvalConfig, evaluate  # noqa: E402
from train.fit_config import load_fit_config  # noqa: E402
from train.metrics import CLASS_NAMES  # noqa: E402
from train.trainer import fit  # noqa: E402


def make_data(data: Path, frames: int, size: str) -> Path:
    """Synthetic scenes + gt-depth shards under `data` (skipped when the index already exists)."""
    shards = data / "shards"
    if (shards / "index.json").is_file():
        return shards
    synth = data / "synth"
    if not (synth.exists() and any(synth.iterdir())):
        subprocess.run(["qseg-pipeline", "synth", str(synth), "--frames", str(frames), "--size", size,
                        "--layout", "raw", "--seed", "0"], check=True)
    subprocess.run(["qseg-pipeline", "labels", str(synth), "--out", str(shards), "--depth", "gt",
                    "--workers", "2"], check=True)
    return shards


def loader_rate(shards: Path, workers: int, batch: int, frames: int) -> float:
    """Frames/s of the training loader alone (augmentation on), over about `frames` frames."""
    ds = ShardDataset([shards], "train", Augment(0.5, 0.2), seed=0)
    keys = [(i % len(ds), 0) for i in range(frames)]
    loader = DataLoader(ds, batch_size=batch, sampler=keys, collate_fn=collate, num_workers=workers)
    t, n = time.perf_counter(), 0
    for b in loader:
        n += len(b.frame_ids)
    return n / (time.perf_counter() - t)


def train_one(arch: str, shards: Path, out: Path, args) -> dict:
    train_frames = len(ShardDataset([shards], "train"))
    epochs = max(1, math.ceil(args.steps / (train_frames // args.batch_size)))
    config = load_fit_config(None, [
        f"data.shards={shards}", f"model.arch={arch}", "model.encoder=resnet18",
        f"data.batch_size={args.batch_size}", f"data.num_workers={args.workers}", f"run.epochs={epochs}",
        f"run.max_steps={args.steps}", f"run.threads={args.threads}", "run.log_every=1",
        f"run.val_max_batches={args.val_batches}", f"optim.lr={args.lr}", "optim.warmup_steps=10"])
    if (out / "last.pt").exists():
        raise SystemExit(f"{out} holds a previous run; remove it or pass another --out")
    summary = fit(config, out, progress=True)
    log = pd.read_csv(out / "train.csv")
    step_s = float(log["step_s"].median())
    return {"summary": summary, "steps": int(log["step"].max()), "seconds": summary["seconds"],
            "median_step_s": step_s, "steps_per_s": 1.0 / step_s,
            "train_frames_per_s": args.batch_size / step_s,
            "mean_data_wait_s": float(log["data_wait_s"].iloc[1:].mean()),
            "first_loss": float(log["loss"].iloc[:5].mean()), "last_loss": float(log["loss"].iloc[-5:].mean())}


def markdown(result: dict) -> str:
    lines = ["| model | steps | s/step | " + " | ".join(CLASS_NAMES) + " | mIoU | "
             + " | ".join(f"Q{lv}" for lv in range(5, -1, -1)) + " | GFLOPs | params (M) |",
             "|---" * 16 + "|"]
    for arch in ("sparse", "dense"):
        r, e = result["train"][arch], result["eval"][arch]
        t1, t3, t4 = e["table1"], e["table3"], e["table4"]
        lines.append(f"| {arch} | {r['steps']} | {r['median_step_s']:.2f} | "
                     + " | ".join(f"{100 * t1['iou'][c]:.1f}" for c in CLASS_NAMES) + f" | {100 * t1['miou']:.1f} | "
                     + " | ".join(f"{v:.1f}" for v in t3["predicted_percent"])
                     + f" | {t4['gflops_per_frame']:.2f} | {t4['params_m']:.2f} |")
    ref = result["eval"]["sparse"]["table3"]["reference_percent"]
    lines.append("| reference | | | | | | | | " + " | ".join(f"{v:.1f}" for v in ref) + " | | |")
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--data", type=Path, default=ROOT / "data" / "bench-train")
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--size", default="640x192")
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--batch-size", type=int, default=2)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest on a shared CPU)")
    p.add_argument("--val-batches", type=int, default=4)
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "bench-train")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "train.json")
    args = p.parse_args()
    t0 = time.perf_counter()
    shards = make_data(args.data, args.frames, args.size)
    torch.set_num_threads(args.threads)
    loader = {f"workers_{w}": loader_rate(shards, w, args.batch_size, 120) for w in (0, args.workers)}
    stamp = time.strftime("%Y%m%d-%H%M%S")
    result = {"qseg_version": __version__, "args": {k: str(v) for k, v in vars(args).items()},
              "loader_frames_per_s": loader, "train": {}, "eval": {}}
    for arch in ("sparse", "dense"):
        run = args.runs / f"{stamp}-{arch}"
        result["train"][arch] = train_one(arch, shards, run, args)
        result["eval"][arch] = evaluate(run / "last.pt", EvalConfig((str(shards),), split="test", cost_frames=2,
                                                                  batch_size=args.batch_size))
    sparse, dense = (result["eval"][a]["table1"]["miou"] for a in ("sparse", "dense"))
    fastest = max(result["train"][a]["train_frames_per_s"] for a in ("sparse", "dense"))
    result["checks"] = {"sparse_over_dense_miou": sparse / dense,
                        "loader_over_train_frames": loader[f"workers_{args.workers}"] / fastest,
                        "sparse_speedup_per_step": result["train"]["dense"]["median_step_s"]
                        / result["train"]["sparse"]["median_step_s"]}
    result["total_seconds"] = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=1, sort_keys=True) + "\n")
    print(markdown(result))
    rates = {a: round(result["train"][a]["train_frames_per_s"], 2) for a in ("sparse", "dense")}
    print(f"\nloader frames/s: {loader}; training frames/s: {rates}")
    print(json.dumps(result["checks"], indent=1), f"\ntotal {result['total_seconds']:.0f} s -> {args.out}")


if __name__ == "__main__":
    main()
