"""GPU check: the numbers no CPU run can give, on one CUDA device, in under 8 minutes.

    python benchmarks/gpu_check.py                    # full (about 5 min on one GPU)
    python benchmarks/gpu_check.py --quick            # fewer repetitions and frames (about 2 min)
    python benchmarks/gpu_check.py --device cpu --tiny   # seconds: the smoke mode the tests run

Measures, with random weights (speed does not depend on what the weights learned):
1. models at 1216x352, batch 1 and 8, AMP (float16 autocast + grad scaling) on CUDA: the sparse
   quadtree network, its dense twin and the dense-lite baseline, ResNet-18: inference (eval,
   no_grad; the quadtree models with the reference quadtree of synthetic road scenes imposed as
   the active set, the tree a trained model would predict) and one training step (forward, loss,
   backward, AdamW step): median ms per batch, frames/s, peak CUDA memory;
2. stereonet (the default StereoNetConfig) pairs/s at 1242x375, through the labelling backend;
3. `qseg-pipeline labels --depth stereonet` frames/s on synthetic 1242x375 scenes (the CLI a user
   runs; the CUDA backend runs in the main process, --workers read and finish the frames).
Writes benchmarks/out/gpu_check.json (or --out) and prints a markdown table.  On CPU the numbers
are only a smoke test (AMP is off there).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from click.testing import CliRunner

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from model_scenes import road_scene_labels, tree_targets  # noqa: E402

from pipeline import __version__  # noqa: E402
from pipeline.cli import main as pipeline_cli  # noqa: E402
from pipeline.depth.backends import StereoNetBackend  # noqa: E402
from pipeline.base.devices import DeviceError, resolve_device  # noqa: E402
from pipeline.base.io_utils import atomic_write_text  # noqa: E402
from pipeline.depth.checkpoint import save_checkpoint  # noqa: E402
from stereonet.config import StereoNetConfig  # noqa: E402
from stereonet.model import build_model as build_stereonet  # noqa: E402
from train.config import ModelConfig  # noqa: E402
from train.dense_lite import DenseOutput, dense_lite_loss  # noqa: E402
from train.loss import quadtree_loss  # noqa: E402
from train.model import build_model  # noqa: E402

ARCHS = ("sparse", "dense", "dense-lite")


@dataclass(frozen=True)
class CheckConfig:
    """What one run measures.  Sizes are (width, height) in pixels."""

    model_size: tuple[int, int] = (1216, 352)
    batches: tuple[int, ...] = (1, 8)
    reps: int = 10
    stereo_size: tuple[int, int] = (1242, 375)
    stereo_reps: int = 10
    stereo_config: dict | None = None  # None: the default StereoNetConfig
    label_frames: int = 40
    label_workers: int = 4


FULL = CheckConfig()
QUICK = CheckConfig(reps=4, stereo_reps=4, label_frames=16)
TINY = CheckConfig(model_size=(128, 64), batches=(1, 2), reps=1, stereo_size=(160, 96), stereo_reps=1,
                   stereo_config={"max_disparity": 32, "feature_channels": 8, "tower_blocks": 1, "cost_channels": 8,
                                  "cost_layers": 1, "refine_channels": (8, 8, 8), "refine_dilations": (1, 2)},
                   label_frames=2, label_workers=1)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed(fn, reps: int, device: torch.device) -> dict:
    """Median and best seconds of `reps` calls after one warm-up, and peak CUDA MiB over them (None on CPU)."""
    fn()
    _sync(device)
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats(device)
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        _sync(device)
        times.append(time.perf_counter() - t)
    peak = torch.cuda.max_memory_allocated(device) / 2**20 if device.type == "cuda" else None  # CUDA only
    return {"median_s": statistics.median(times), "best_s": min(times), "peak_mib": peak}


def _batch_inputs(arch: str, batch: int, size: tuple[int, int], device: torch.device):
    """(images (B, 3, H, W), targets or None, dense labels (B, H, W)) from synthetic road scenes."""
    width, height = size
    # The scene generator draws cars up to ~350 px wide: render at least 384x128, then resize (nearest).
    maps = [cv2.resize(road_scene_labels(max(height, 128), max(width, 384), seed), (width, height),
                       interpolation=cv2.INTER_NEAREST) for seed in range(batch)]
    images = torch.rand(batch, 3, height, width, generator=torch.Generator().manual_seed(0)).to(device)
    labels = torch.from_numpy(np.stack(maps)).to(device)
    if arch == "dense-lite":
        return images, None, labels
    targets = [t._replace(coords=t.coords.to(device), value=t.value.to(device)) for t in tree_targets(maps)]
    return images, targets, labels


def model_calls(arch: str, batch: int, size: tuple[int, int], device: torch.device, amp: bool):
    """(inference fn, training-step fn) for one arch and batch size, weights random (seed 0)."""
    torch.manual_seed(0)
    model = build_model(ModelConfig(arch=arch, encoder="resnet18")).to(device)
    optimizer = torch.optim.AdamW(model.parameters(), lr=1e-4)
    scaler = torch.amp.GradScaler(device.type, enabled=amp)
    images, targets, labels = _batch_inputs(arch, batch, size, device)
    weights = model.cfg.level_weights

    def loss_of(output):
        if isinstance(output, DenseOutput):
            return dense_lite_loss(output, labels)[0]
        return quadtree_loss(output, targets, weights)[0]

    def infer():
        model.eval()
        with torch.no_grad(), torch.autocast(device.type, dtype=torch.float16, enabled=amp):
            model(images, targets)

    def train_step():
        model.train()
        with torch.autocast(device.type, dtype=torch.float16, enabled=amp):
            loss = loss_of(model(images, targets))
        optimizer.zero_grad(set_to_none=True)
        scaler.scale(loss).backward()
        scaler.step(optimizer)
        scaler.update()

    return infer, train_step


def check_models(cfg: CheckConfig, device: torch.device, amp: bool) -> list[dict]:
    rows = []
    for batch in cfg.batches:
        for arch in ARCHS:
            infer, train_step = model_calls(arch, batch, cfg.model_size, device, amp)
            for call, fn in (("inference", infer), ("train_step", train_step)):
                t = timed(fn, cfg.reps, device)
                rows.append({"arch": arch, "batch": batch, "call": call, "ms_per_batch": 1000 * t["median_s"],
                             "best_ms_per_batch": 1000 * t["best_s"], "frames_per_s": batch / t["median_s"],
                             "peak_mib": t["peak_mib"]})
                print(f"  {arch:<10} batch {batch} {call:<10} {rows[-1]['ms_per_batch']:9.1f} ms "
                      f"({rows[-1]['frames_per_s']:.1f} frames/s)", flush=True)
            if device.type == "cuda":
                torch.cuda.empty_cache()
    return rows


def _stereonet_checkpoint(cfg: CheckConfig, path: Path) -> Path:
    net_cfg = StereoNetConfig.from_dict(cfg.stereo_config) if cfg.stereo_config else StereoNetConfig()
    torch.manual_seed(0)
    save_checkpoint(path, build_stereonet(net_cfg), step=0)
    return path


def check_stereonet(cfg: CheckConfig, checkpoint: Path, device: torch.device) -> dict:
    """Pairs/s of the labelling backend on one random pair at cfg.stereo_size."""
    backend = StereoNetBackend(checkpoint, str(device))
    width, height = cfg.stereo_size
    rng = np.random.default_rng(0)
    left, right = (rng.integers(0, 255, (height, width, 3), dtype=np.uint8) for _ in range(2))
    t = timed(lambda: backend.disparity(left, right), cfg.stereo_reps, device)
    return {"size": f"{width}x{height}", "ms_per_pair": 1000 * t["median_s"], "pairs_per_s": 1 / t["median_s"],
            "peak_mib": t["peak_mib"], "model_config": backend.model.cfg.to_dict()}


def _invoke(args: list[str]) -> str:
    """stdout of `qseg-pipeline ARGS` run in this process; a failure stops the check naming the command."""
    result = CliRunner().invoke(pipeline_cli, args, catch_exceptions=False)
    if result.exit_code != 0:
        raise SystemExit(f"qseg-pipeline {' '.join(args)} failed: {result.output.strip()[-400:]}")
    return result.stdout


def check_labels(cfg: CheckConfig, checkpoint: Path, device: torch.device, work: Path) -> dict:
    """`qseg-pipeline labels --depth stereonet` on cfg.label_frames synthetic frames at cfg.stereo_size."""
    width, height = cfg.stereo_size
    synth = work / "synth"
    _invoke(["synth", str(synth), "--frames", str(cfg.label_frames), "--size", f"{width}x{height}",
             "--layout", "raw", "--seed", "0"])
    summary = json.loads(_invoke(["labels", str(synth), "--out", str(work / "shards"), "--depth", "stereonet",
                                  "--checkpoint", str(checkpoint), "--device", str(device), "--workers",
                                  str(cfg.label_workers), "--json", "--no-progress"]))
    frames = max(1, summary["frames"])
    return {"frames": summary["frames"], "workers": cfg.label_workers, "frames_per_s": summary["frames_per_second"],
            "ms_per_frame_by_step": {k: 1000 * v / frames for k, v in summary["step_seconds"].items()}}


def _mib(row: dict) -> str:
    return "-" if row["peak_mib"] is None else f"{row['peak_mib']:.0f}"


def markdown(report: dict) -> str:
    """One table of the model rows, then the stereo and labelling lines."""
    lines = [f"device: {report['device_name']}; AMP {'on' if report['amp'] else 'off'}; "
             f"models at {report['config']['model_size'][0]}x{report['config']['model_size'][1]}, ResNet-18", "",
             "| model | batch | inference ms/batch | inference frames/s | train step ms | train frames/s "
             "| peak MiB (infer / train) |", "|---|---|---|---|---|---|---|"]
    rows = {(r["arch"], r["batch"], r["call"]): r for r in report["models"]}
    for batch in report["config"]["batches"]:
        for arch in ARCHS:
            i, t = rows[(arch, batch, "inference")], rows[(arch, batch, "train_step")]
            lines.append(f"| {arch} | {batch} | {i['ms_per_batch']:.1f} | {i['frames_per_s']:.1f} | "
                         f"{t['ms_per_batch']:.1f} | {t['frames_per_s']:.1f} | {_mib(i)} / {_mib(t)} |")
    st, lb = report["stereonet"], report["labels"]
    lines += ["", f"stereonet at {st['size']}: {st['ms_per_pair']:.1f} ms/pair = {st['pairs_per_s']:.1f} pairs/s",
              f"labels --depth stereonet: {lb['frames_per_s']} frames/s over {lb['frames']} frames "
              f"(--workers {lb['workers']})"]
    return "\n".join(lines)


def run_check(cfg: CheckConfig, device: torch.device, work: Path) -> dict:
    """Every measurement of `cfg` on `device`; scratch files under `work`."""
    amp = device.type == "cuda"
    t0 = time.perf_counter()
    print(f"models at {cfg.model_size[0]}x{cfg.model_size[1]}:", flush=True)
    models = check_models(cfg, device, amp)
    checkpoint = _stereonet_checkpoint(cfg, work / "stereonet.pt")
    stereo = check_stereonet(cfg, checkpoint, device)
    labels = check_labels(cfg, checkpoint, device, work)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"cpu ({os.cpu_count()} cores)"
    return {"qseg_version": __version__, "torch": torch.__version__, "device": str(device), "device_name": name,
            "amp": amp, "config": asdict(cfg), "models": models, "stereonet": stereo, "labels": labels,
            "seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--device", default="cuda", help="cuda (default), cuda:N or cpu")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--quick", action="store_true", help="fewer repetitions and frames (about 2 min on a GPU)")
    mode.add_argument("--tiny", action="store_true", help="tiny sizes: a smoke test that finishes in seconds")
    p.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "out" / "gpu_check.json")
    args = p.parse_args(argv)
    try:
        device = resolve_device(args.device, "--device")
    except DeviceError as exc:
        raise SystemExit(f"{exc} (no CUDA device here? pass --device cpu --tiny for the smoke test)") from None
    cfg = TINY if args.tiny else QUICK if args.quick else FULL
    with tempfile.TemporaryDirectory(prefix="qseg-gpu-check-") as work:
        report = run_check(cfg, device, Path(work))
    report["mode"] = "tiny" if args.tiny else "quick" if args.quick else "full"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(args.out, json.dumps(report, indent=1) + "\n")
    atomic_write_text(args.out.with_suffix(".md"), markdown(report) + "\n")
    print("\n" + markdown(report) + f"\n\n{report['seconds']:.0f} s -> {args.out}")
    return report


if __name__ == "__main__":
    main()
