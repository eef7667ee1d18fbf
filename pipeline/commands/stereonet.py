"""`qseg-pipeline stereonet train | eval | predict`: the stereo depth stage's command-line shell."""

from __future__ import annotations

import json
import math
from pathlib import Path

import click

from pipeline import __version__
from pipeline.depth.registry import backend_names
from pipeline.commands.cli_errors import user_errors, writing
from pipeline.commands.config_flags import ConfigValues, config_options
from pipeline.commands.options import POSITIVE_FLOAT, SizeType, device_option, json_option, progress_option
from stereonet.config import StereoNetConfig
from pipeline.depth.training import TrainConfig

# torch, cv2 and the stage's library are imported by each command when it runs (or via TrainConfig
# for `stereonet --help`), never by `qseg-pipeline --help`.


def _threads(n: int) -> None:
    # One thread by default: on a shared 2-core machine torch's two OpenMP threads are up to 30x
    # slower than one whenever another process holds a core (measured on this stage's workload).
    import cv2
    import torch

    if n < 0:
        raise click.BadParameter(f"{n}: must be >= 0", param_hint="--threads")
    if n:
        torch.set_num_threads(n)
        cv2.setNumThreads(n)


_THREADS = click.option("--threads", default=1, show_default=True,
                        help="torch CPU threads (0 = torch's default: one per core).")
_BACKEND = click.option("--backend", "backend_name", required=True, type=click.Choice(backend_names()))
_CHECKPOINT = click.option("--checkpoint", type=click.Path(dir_okay=False),
                           help="stereonet checkpoint file  [default: the shipped network, pipeline/weights/stereonet-kitti.pt]")


def _rows(manifest, split: str, limit: int | None) -> list[int]:
    from pipeline.depth.training_data import select_rows

    rows = select_rows(manifest.rows["split"], split)
    if not rows:
        raise click.ClickException(f"{manifest.root}: no frames in split {split!r}")
    return rows[:limit] if limit else rows


@click.group("stereonet")
def stereonet() -> None:
    """Self-supervised stereo depth: train the network, evaluate any backend, write disparity pictures.

    \b
    Example:
      qseg-pipeline stereonet train runs/stereonet/manifest.csv --out runs/stereonet --steps 300
      qseg-pipeline stereonet eval data/heldout --backend sgbm --json
    """


TRAIN_FLAGS = ("steps", "minutes", "batch_size", "crop", "lr", "supervision", "seed", "workers")


@stereonet.command("train")
@click.argument("manifest", type=click.Path(exists=True))
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Run directory (checkpoints, loss.csv).")
@click.option("--init", "init", type=click.Path(dir_okay=False),
              help="Start a fresh run from this stereonet checkpoint's weights (same max-disparity and downsample).")
@click.option("--split", default="train", show_default=True, help="Manifest split to train on (or 'all').")
@click.option("--resume", is_flag=True, help="Continue from OUT/last.pt (its config wins).")
@click.option("--proxy-cache", type=click.Path(file_okay=False), default=None,
              help="Folder of cached SGBM proxy targets (--supervision sgbm), shared by reruns and runs on the "
                   "same frames  [default: OUT/proxy-cache]")
@device_option()
@progress_option("No progress bars.")
@_THREADS
@config_options({"train": TrainConfig, "model": StereoNetConfig}, {"train": TRAIN_FLAGS, "model": ("max_disparity",)},
                example="train.checkpoint_every=100",
                shown={"train.crop": f"{TrainConfig.crop[1]}x{TrainConfig.crop[0]}"},
                types={"train.crop": SizeType(hw=True), "train.lr": POSITIVE_FLOAT,
                       "train.supervision": click.Choice(["none", "gt", "sgbm"])})
def train_cmd(manifest, out, init, split, resume, proxy_cache, device, no_progress, threads,
              config: ConfigValues) -> None:
    """Train the stereo network on MANIFEST (a manifest CSV or a KITTI root) without labels.

    Photometric reconstruction (SSIM + L1), edge-aware smoothness and left-right consistency on
    random crops; OUT/last.pt is written every 50 steps, OUT/stereonet.pt when the budget is spent.
    Frames are read from disk as they are sampled (any number, any sizes), by --workers processes;
    the same command and seed give bit-identical weights, also after --resume.  Under torchrun
    (`torchrun --nproc_per_node N -m pipeline.cli stereonet train ...`) each process trains on its
    own crops and only rank 0 writes.
    Every field of TrainConfig ([train]) and StereoNetConfig ([model]) can be set with --set or
    --config, also those without a flag (e.g. --set train.checkpoint_every=100).

    \b
    Example:
      qseg-pipeline stereonet train runs/stereonet/manifest.csv --out runs/stereonet --steps 300
      qseg-pipeline stereonet train runs/kitti/manifest.csv --out runs/adapt --init model.pt \\
          --supervision sgbm --steps 300 --crop 512x160 --batch-size 2
    """
    from pipeline.base.run_interrupt import TERMINATED_EXIT, Terminated, interrupt_guard
    from pipeline.inputs.manifest import manifest_or_root
    from pipeline.depth.proxy_cache import ProxyCache
    from pipeline.depth.training_data import ManifestSource
    from pipeline.depth.training import LAST, train
    from stereonet.sgbm import SgbmConfig

    _threads(threads)
    if resume and init:
        raise click.UsageError("--init starts a fresh run and --resume continues OUT/last.pt (which already "
                               "records where it started): give one of them")
    if config.raw.get("train", {}).get("minutes") == 0:  # --minutes 0: no cap, as the help says
        config.raw["train"]["minutes"] = None
    cfg: TrainConfig = config.build("train")
    model_cfg: StereoNetConfig = config.build("model")
    loss_cfg = loss_config(cfg.supervision)
    with user_errors():
        man = manifest_or_root(manifest)
        source = ManifestSource(man, _rows(man, split, None))
        provenance = {"manifest": str(manifest), "manifest_hash": man.content_hash, "split": split,
                      "frames": len(source), "qseg_version": __version__}
        proxies = ProxyCache(Path(proxy_cache) if proxy_cache else Path(out) / "proxy-cache", SgbmConfig())
        if cfg.supervision == "sgbm":
            provenance["proxy_sgbm_config"] = proxies.cfg.to_dict()
        try:
            with writing(out), interrupt_guard():  # SIGTERM unwinds like Ctrl-C: .lock and temp files go
                final = train(source, Path(out), cfg, model_cfg, loss_cfg, provenance,
                              resume=resume, device=device, show_progress=not no_progress, log=click.echo, init=init,
                              warn=lambda m: click.echo(f"warning: {m}", err=True), proxies=proxies)
        except KeyboardInterrupt as stop:
            how = "terminated (SIGTERM)" if isinstance(stop, Terminated) else "interrupted"
            kept = (f"{Path(out) / LAST} is kept, --resume continues from it" if (Path(out) / LAST).exists()
                    else "no checkpoint was written yet")
            click.echo(f"stereonet train: {how}; {kept}", err=True)
            raise SystemExit(TERMINATED_EXIT if isinstance(stop, Terminated) else 130) from None
    if final is not None:
        click.echo(f"checkpoint: {final}")


def loss_config(supervision: str):
    """The objective of each --supervision mode.

    With targets (gt, sgbm) the candidate cross-entropy trains the matcher directly and replaces the
    photometric cost-volume bootstrap; sgbm also drops the mirrored left-right pass (it doubles the
    cost of a step, and mirrored samples still come from flip_prob with their own proxies).
    """
    from stereonet.objective import LossConfig

    if supervision == "gt":
        return LossConfig(supervised=1.0, candidate_ce=1.0, cost_volume=0.0)
    if supervision == "sgbm":
        return LossConfig(proxy=1.0, candidate_ce=1.0, cost_volume=0.0, lr_consistency=0.0)
    return LossConfig()


def _table(summary: dict) -> str:
    from stereonet.evaluate import METRICS

    head = " ".join(f"{k:>8}" for k in ["frames", *METRICS])
    vals = " ".join(f"{summary['frames']:>8d}" if k == "frames" else f"{summary[k]:>8.4f}" for k in ["frames", *METRICS])
    return f"{head}\n{vals}"


@stereonet.command("eval")
@click.argument("manifest", type=click.Path(exists=True))
@_BACKEND
@_CHECKPOINT
@click.option("--split", default="all", show_default=True, help="Manifest split to evaluate (or 'all').")
@click.option("--limit", type=int, default=None, help="Evaluate only the first N frames of the split.")
@device_option("torch device for stereonet")
@json_option("the summary and per-frame rows")
@progress_option()
@_THREADS
def eval_cmd(manifest, backend_name, checkpoint, split, limit, device, as_json, no_progress, threads) -> None:
    """Score a depth backend on every frame of MANIFEST that has GT disparity.

    EPE (px), D1-all, bad-1/2/3, density (fractions), depth abs rel, RMSE (m), delta < 1.25,
    seconds per frame.  Invalid pixels are filled KITTI-style before scoring.

    \b
    Example:
      qseg-pipeline stereonet eval runs/stereonet/manifest.csv --backend stereonet \\
          --checkpoint runs/stereonet/stereonet.pt --split test --json
    """
    from tqdm import tqdm

    from pipeline.depth.backends import make_backend
    from pipeline.depth.scores import evaluate_frames
    from pipeline.inputs.manifest import manifest_or_root
    from stereonet.evaluate import summarize

    _threads(threads)
    with user_errors():
        backend = make_backend(backend_name, checkpoint, device)
        man = manifest_or_root(manifest)
        frames = (man.load_frame(i) for i in _rows(man, split, limit))
        rows = evaluate_frames(tqdm(frames, desc=f"eval {backend_name}", unit="frame", disable=no_progress), backend)
    if not rows:
        raise click.ClickException(f"{manifest}: no frame of split {split!r} has GT disparity")
    summary = summarize(rows)
    if as_json:
        clean = lambda v: None if isinstance(v, float) and not math.isfinite(v) else v  # noqa: E731
        click.echo(json.dumps({"backend": backend.config(), "manifest": str(manifest), "split": split,
                               "summary": {k: clean(v) for k, v in summary.items()},
                               "frames": [{k: clean(v) for k, v in r.items()} for r in rows]}, indent=1))
    else:
        click.echo(f"backend {backend_name} on {manifest} (split {split}):")
        click.echo(_table(summary))


@stereonet.command("predict")
@click.argument("manifest", type=click.Path(exists=True))
@_BACKEND
@_CHECKPOINT
@click.option("--out", required=True, type=click.Path(file_okay=False), help="Folder for <frame_id>.png.")
@click.option("--split", default="all", show_default=True)
@click.option("--limit", type=int, default=8, show_default=True, help="At most N frames (0 = all).")
@click.option("--max-disp", type=POSITIVE_FLOAT, default=None, help="Disparity (px) at the top of the colour map.")
@device_option()
@_THREADS
def predict_cmd(manifest, backend_name, checkpoint, out, split, limit, max_disp, device, threads) -> None:
    """Write colourised disparity PNGs (left image above, disparity below; invalid = black).

    \b
    Example:
      qseg-pipeline stereonet predict data/synth --backend sgbm --out /tmp/disp --limit 4
    """
    import numpy as np

    from pipeline.depth.backends import make_backend
    from pipeline.base.draw import save_png
    from pipeline.inputs.manifest import manifest_or_root
    from stereonet.colorize import colorize_disparity

    _threads(threads)
    with user_errors():
        backend = make_backend(backend_name, checkpoint, device)
        man = manifest_or_root(manifest)
        for i in _rows(man, split, limit or None):
            frame = man.load_frame(i)
            res = backend(frame)
            picture = np.concatenate([frame.left, colorize_disparity(res.disparity, res.valid, max_disp)], 0)
            path = Path(out) / f"{frame.frame_id}.png"
            with writing(path):
                save_png(path, picture)
            click.echo(f"{path}")


@stereonet.command("export")
@click.argument("checkpoint", type=click.Path(exists=True, dir_okay=False))
@click.argument("dest", type=click.Path(dir_okay=False))
def export_cmd(checkpoint, dest) -> None:
    """Write CHECKPOINT's network to DEST for shipping: weights, architecture, training config and
    provenance, without the optimizer state or timings (so equal weights give equal bytes).

    \b
    Example:
      qseg-pipeline stereonet export runs/stereonet-ship/real/stereonet.pt pipeline/weights/stereonet-kitti.pt
    """
    from pipeline.depth.checkpoint import export_checkpoint

    with user_errors(), writing(dest):
        export_checkpoint(checkpoint, dest)
    click.echo(f"exported {checkpoint} -> {dest}")

