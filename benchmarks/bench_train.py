"""Acceptance benchmark of the trainer: sparse vs dense twin vs dense-lite ResNet-18, `--depth gt` shards.

    flock /tmp/qseg-heavy.lock python benchmarks/bench_train.py --steps 100   # 46 min on the shared 2-core CPU
    python benchmarks/bench_train.py --frames 40 --steps 10                 # a quick smoke run

1. Data: `qseg-pipeline synth` (FRAMES frames at SIZE) and `qseg-pipeline labels --depth gt`, reused
   when DATA already holds them.
2. Loader alone: frames/s of the training DataLoader (augmentation on) with 0 and N workers.
3. Training: `train.trainer.fit` for the sparse quadtree network, its dense twin (every level on
   the full grid) and the conventional dense-lite baseline (train.dense_lite: FPN head to stride 4,
   bilinear logits, pixel cross-entropy), all with the ResNet-18 encoder, the same STEPS, batch
   size, data and seed; the pure step rate comes from the per-step times in train.csv.
4. Evaluation on the test split, predicted structure: Table I (IoU, mIoU), the boundary IoU
   (train.boundary, 3 px), Table III (level distribution; not for dense-lite) and Table IV cost
   (GFLOPs = FlopCounterMode, 2 per multiply-add; ms/frame median over COST_FRAMES frames, batch 1).
Targets: issue 7: sparse mIoU >= 95 % of the dense twin's; loader frames/s >= 5x training frames/s.
Issue 13, sparse against dense-lite: mIoU within 1 point or better, boundary IoU better, CPU
ms/frame no worse than 1.5x.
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

from labels.classes import CLASS_NAMES  # noqa: E402
from pipeline import __version__  # noqa: E402
from pipeline.report import paper_figures as paper  # noqa: E402
from pipeline.base.io_utils import atomic_write_text  # noqa: E402
from train.data import Augment, ShardDataset, collate  # noqa: E402
from train.dense_lite import DenseOutput, dense_lite_loss  # noqa: E402
from train.evaluate import EvalConfig, evaluate, model_from_checkpoint, predict_maps  # noqa: E402
from train.fit_config import load_fit_config  # noqa: E402
from train.loss import quadtree_loss  # noqa: E402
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


ARCHS = ("sparse", "dense", "dense-lite")


def markdown(result: dict) -> str:
    """The one table (accuracy, boundaries, cost) and the sparse model's level distribution."""
    lines = ["| model | steps | train s/step (run / interleaved) | mIoU | boundary mIoU | " + " | ".join(f"IoU {c}" for c in CLASS_NAMES)
             + " | GFLOPs/frame | ms/frame | peak MiB | params (M) |", "|---" * 14 + "|"]
    for arch in ARCHS:
        r, e = result["train"][arch], result["eval"][arch]
        t1, t4, b = e["table1"], e["table4"], e["boundary"]
        inter = result.get("train_step_interleaved", {}).get(arch)
        step = f"{r['median_step_s']:.2f} / " + (f"{inter['median_s']:.2f}" if inter else "-")
        lines.append(f"| {arch} | {r['steps']} | {step} | {100 * t1['miou']:.1f} | "
                     f"{100 * b['miou']:.1f} | " + " | ".join(f"{100 * t1['iou'][c]:.1f}" for c in CLASS_NAMES)
                     + f" | {t4['gflops_per_frame']:.2f} | {_ms(result, arch):.0f} | {t4['peak_memory_mb']:.0f} | "
                     f"{t4['params_m']:.2f} |")
    lines += ["", "| level share (%) | " + " | ".join(f"Q{lv}" for lv in range(5, -1, -1)) + " |", "|---" * 7 + "|"]
    for arch in ("sparse", "dense"):
        t3 = result["eval"][arch]["table3"]
        lines.append(f"| {arch} predicted | " + " | ".join(f"{v:.1f}" for v in t3["predicted_percent"]) + " |")
    ref = result["eval"]["sparse"]["table3"]["reference_percent"]
    lines.append("| reference | " + " | ".join(f"{v:.1f}" for v in ref) + " |")
    return "\n".join(lines)


def beside_paper(result: dict) -> str:
    """Tables I, II (diagonal), III and IV of this run (ResNet-18) beside the paper's ResNet-18 rows."""
    ev = result["eval"]
    ours = [(f"{arch} (this run)", ev[arch]) for arch in ARCHS]
    theirs = [("paper dense", "dense18"), ("paper sparse", "sparse18")]
    cls = CLASS_NAMES
    lines = ["| Table I: IoU (%) | " + " | ".join(cls) + " | mIoU |", "|---" * (len(cls) + 2) + "|"]
    lines += [f"| {name} | " + " | ".join(f"{100 * e['table1']['iou'][c]:.1f}" for c in cls)
              + f" | {100 * e['table1']['miou']:.1f} |" for name, e in ours]
    lines += [f"| {name} | " + " | ".join(f"{paper.TABLE1_IOU[k][c]:.1f}" for c in cls)
              + f" | {paper.TABLE1_IOU[k]['miou']:.1f} |" for name, k in theirs]
    lines += ["", "| Table II diagonal (%) | " + " | ".join(cls) + " |", "|---" * (len(cls) + 1) + "|"]
    for name, e in ours:
        t2 = e["table2"]
        lines.append(f"| {name} | " + " | ".join(f"{t2['percent'][t2['rows'].index(c)][t2['cols'].index(c)]:.1f}"
                                              for c in cls) + " |")
    lines += [f"| {name} | " + " | ".join(f"{paper.TABLE2_DIAGONAL[k][c]:.1f}" for c in cls) + " |"
              for name, k in theirs]
    lines += ["", "| Table III: area per level (%) | Q5 | Q4 | Q3 | Q2 | Q1 | Q0 |", "|---" * 7 + "|"]
    lines += [f"| {arch} predicted (this run) | " + " | ".join(f"{v:.1f}" for v in ev[arch]["table3"]["predicted_percent"])
              + " |" for arch in ("sparse", "dense")]
    lines.append("| reference quadtrees (this run) | "
                 + " | ".join(f"{v:.1f}" for v in ev["sparse"]["table3"]["reference_percent"]) + " |")
    lines.append("| paper sparse predicted | " + " | ".join(f"{v:.1f}" for v in paper.TABLE3_LEVEL_PERCENT["sparse18"])
                 + " |")
    h, w = ev["sparse"]["image_size"]
    lines += ["", "| Table IV | GFLOPs | at | params (M) | peak memory |", "|---" * 5 + "|"]
    lines += [f"| {name} | {e['table4']['gflops_per_frame']:.1f} (2 per multiply-add) | {w}x{h} | "
              f"{e['table4']['params_m']:.1f} | {e['table4']['peak_memory_mb']:.0f} MiB (CPU RSS) |" for name, e in ours]
    lines += [f"| {name} | {paper.TABLE4_COST[k]['gflops']:.0f} (convention not stated) | not stated | "
              f"{paper.TABLE4_COST[k]['params_m']} | {paper.TABLE4_COST[k]['memory_gb']} GB |" for name, k in theirs]
    return "\n".join(lines)


def interleaved_latency(result: dict, shards: Path, frames: int, reps: int) -> dict:
    """ms/frame (batch 1, CPU, predicted structure) of the three final checkpoints, timed in turn on the
    same test frames so that a load change on the shared machine hits every model alike.

    Per model: one warm-up call per frame, then `reps` rounds; in each round every model runs every
    frame once.  Returns arch -> {"median_ms", "best_ms"} over the rounds' per-frame means."""
    device = torch.device("cpu")
    models = {a: model_from_checkpoint(result["eval"][a]["checkpoint"], device)[0] for a in ARCHS}
    test = ShardDataset([shards], "test")
    images = [test[i]["image"][None] for i in range(min(frames, len(test)))]
    for model in models.values():
        for image in images:
            predict_maps(model, image)
    rounds: dict[str, list[float]] = {a: [] for a in ARCHS}
    for _ in range(reps):
        for arch, model in models.items():
            t = time.perf_counter()
            for image in images:
                predict_maps(model, image)
            rounds[arch].append(1000 * (time.perf_counter() - t) / len(images))
    return {a: {"median_ms": float(sorted(v)[len(v) // 2]), "best_ms": min(v), "rounds_ms": v, "frames": len(images)}
            for a, v in rounds.items()}


def interleaved_train_step(result: dict, shards: Path, batch_size: int, reps: int) -> dict:
    """Seconds per training step (forward, loss, backward, AdamW step; batch of `batch_size` training
    frames) of the three final checkpoints, timed in turn like `interleaved_latency`: the run's own
    per-step times were taken one model after the other, under whatever load each met."""
    device = torch.device("cpu")
    batch = collate([ShardDataset([shards], "train")[i] for i in range(batch_size)])
    steps = {}
    for arch in ARCHS:
        model = model_from_checkpoint(result["eval"][arch]["checkpoint"], device)[0].train()
        optimizer = torch.optim.AdamW(model.parameters(), lr=1e-6)
        weights = model.cfg.level_weights

        def step(model=model, optimizer=optimizer, weights=weights):
            output = model(batch.images, batch.targets)
            if isinstance(output, DenseOutput):
                loss = dense_lite_loss(output, batch.labels)[0]
            else:
                loss = quadtree_loss(output, batch.targets, weights)[0]
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        step()  # warm-up
        steps[arch] = step
    rounds: dict[str, list[float]] = {a: [] for a in ARCHS}
    for _ in range(reps):
        for arch, step in steps.items():
            t = time.perf_counter()
            step()
            rounds[arch].append(time.perf_counter() - t)
    return {a: {"median_s": float(sorted(v)[len(v) // 2]), "best_s": min(v), "rounds_s": v} for a, v in rounds.items()}


def _ms(result: dict, arch: str) -> float:
    """ms/frame of `arch`: the interleaved timing when the run has it, else eval's Table IV."""
    if "latency" in result:
        return result["latency"][arch]["median_ms"]
    return result["eval"][arch]["table4"]["ms_per_frame"]


def checks(result: dict, workers: int) -> dict:
    """Ratios behind the targets (issue 7 and issue 13), from one run's measurements."""
    ev, tr = result["eval"], result["train"]
    fastest = max(tr[a]["train_frames_per_s"] for a in ARCHS)
    sparse, lite = ev["sparse"], ev["dense-lite"]
    out = {"sparse_over_dense_miou": sparse["table1"]["miou"] / ev["dense"]["table1"]["miou"],
           "loader_over_train_frames": result["loader_frames_per_s"][f"workers_{workers}"] / fastest,
           "sparse_speedup_per_step": tr["dense"]["median_step_s"] / tr["sparse"]["median_step_s"],
           "sparse_minus_lite_miou_points": 100 * (sparse["table1"]["miou"] - lite["table1"]["miou"]),
           "sparse_minus_lite_boundary_points": 100 * (sparse["boundary"]["miou"] - lite["boundary"]["miou"]),
           "sparse_over_lite_ms_per_frame": _ms(result, "sparse") / _ms(result, "dense-lite"),
           "sparse_over_lite_gflops": sparse["table4"]["gflops_per_frame"] / lite["table4"]["gflops_per_frame"],
           "sparse_over_lite_train_s_per_step": tr["sparse"]["median_step_s"] / tr["dense-lite"]["median_step_s"]}
    if "train_step_interleaved" in result:
        inter = result["train_step_interleaved"]
        out["sparse_over_lite_train_s_per_step_interleaved"] = inter["sparse"]["median_s"] / inter["dense-lite"]["median_s"]
        out["dense_over_sparse_train_s_per_step_interleaved"] = inter["dense"]["median_s"] / inter["sparse"]["median_s"]
    out["targets_vs_lite"] = {"miou_within_1_point": out["sparse_minus_lite_miou_points"] >= -1.0,
                              "boundary_better": out["sparse_minus_lite_boundary_points"] > 0.0,
                              "ms_per_frame_at_most_1.5x": out["sparse_over_lite_ms_per_frame"] <= 1.5}
    return out


def retime(args) -> None:
    """--latency-from: add the interleaved ms/frame to a result written before it existed, redo the checks."""
    torch.set_num_threads(args.threads)
    result = json.loads(args.latency_from.read_text())
    shards = Path(result["args"]["data"]) / "shards"
    result["latency"] = interleaved_latency(result, shards, args.cost_frames, args.latency_reps)
    result["train_step_interleaved"] = interleaved_train_step(result, shards, int(result["args"]["batch_size"]),
                                                              args.latency_reps)
    result["latency_note"] = f"timed after the run by --latency-from, {time.strftime('%Y-%m-%d %H:%M:%S')}"
    result["checks"] = checks(result, int(result["args"]["workers"]))
    atomic_write_text(args.latency_from, json.dumps(result, indent=1, sort_keys=True) + "\n")
    atomic_write_text(args.latency_from.with_suffix(".md"), markdown(result) + "\n\n" + beside_paper(result) + "\n")
    print(markdown(result) + "\n\n" + beside_paper(result) + "\n" + json.dumps(result["checks"], indent=1))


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
    p.add_argument("--cost-frames", type=int, default=8, help="frames timed (batch 1) for ms/frame")
    p.add_argument("--latency-reps", type=int, default=5, help="interleaved rounds of the ms/frame timing")
    p.add_argument("--latency-from", type=Path, default=None,
                   help="only (re)time the checkpoints of this earlier result JSON, interleaved, and update it")
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "bench-train")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "train.json")
    args = p.parse_args()
    if args.latency_from is not None:
        return retime(args)
    t0 = time.perf_counter()
    shards = make_data(args.data, args.frames, args.size)
    torch.set_num_threads(args.threads)
    loader = {f"workers_{w}": loader_rate(shards, w, args.batch_size, 120) for w in (0, args.workers)}
    stamp = time.strftime("%Y%m%d-%H%M%S")
    result = {"qseg_version": __version__, "args": {k: str(v) for k, v in vars(args).items()},
              "loader_frames_per_s": loader, "train": {}, "eval": {}}
    for arch in ARCHS:
        run = args.runs / f"{stamp}-{arch}"
        result["train"][arch] = train_one(arch, shards, run, args)
        result["eval"][arch] = evaluate(run / "last.pt", EvalConfig((str(shards),), split="test",
                                                                  cost_frames=args.cost_frames,
                                                                  batch_size=args.batch_size))
    result["latency"] = interleaved_latency(result, shards, args.cost_frames, args.latency_reps)
    result["train_step_interleaved"] = interleaved_train_step(result, shards, args.batch_size, args.latency_reps)
    result["checks"] = checks(result, args.workers)
    result["total_seconds"] = time.perf_counter() - t0
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(result, indent=1, sort_keys=True) + "\n")
    atomic_write_text(args.out.with_suffix(".md"), markdown(result) + "\n\n" + beside_paper(result) + "\n")
    print(markdown(result) + "\n\n" + beside_paper(result))
    rates = {a: round(result["train"][a]["train_frames_per_s"], 2) for a in ARCHS}
    print(f"\nloader frames/s: {loader}; training frames/s: {rates}")
    print(json.dumps(result["checks"], indent=1), f"\ntotal {result['total_seconds']:.0f} s -> {args.out}")


if __name__ == "__main__":
    main()
