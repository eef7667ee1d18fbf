"""The stereo network's training loop: random crops of in-memory pairs, Adam, a step budget (and an
optional wall-clock cap).  In `pipeline`, not `stereonet`, because it writes files (the network,
losses and objective it drives are stereonet's compute on tensors).

Writes into `out/`: `last.pt` (atomic, every `checkpoint_every` steps: resumable), `stereonet.pt`
(only when the run ends: the finished model), `loss.csv` (one row per `log_every` steps).

Every schedule (the lr drop, the cost-volume decay) is a function of the step alone, so the same
command with the same seed and thread count gives the same checkpoint on a fast or a slow machine.
The wall-clock cap only decides whether the run ends early; when it does, the run says so (a
warning) and the checkpoint records it under `"budget"`.
"""

from __future__ import annotations

import csv
import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import torch
from tqdm import tqdm

from pipeline import __version__
from pipeline.devices import resolve_device
from pipeline.errors import TrainingDiverged
from pipeline.stereo_checkpoint import load_init, read_checkpoint, save_checkpoint
from pipeline.stereo_data import PairBank
from stereonet.config import StereoNetConfig
from stereonet.errors import StereoConfigError
from stereonet.model import StereoNet, build_model
from stereonet.objective import LossConfig, compute_loss

__all__ = ["TrainConfig", "TrainingDiverged", "train", "budget_record", "LAST", "FINAL", "LOG"]

LAST, FINAL, LOG = "last.pt", "stereonet.pt", "loss.csv"
_LOG_FIELDS = ["step", "elapsed_s", "lr", "total", "photometric", "smoothness", "lr_consistency",
               "cost_volume", "supervised", "proxy", "candidate_ce"]


@dataclass(frozen=True)
class TrainConfig:
    """steps: the budget.  minutes: an optional wall-clock cap of one invocation (None: no cap); a run
    it stops early is marked `stopped_early` in the checkpoint's `"budget"` entry.
    crop: (height, width) px of the random crops, clipped to the frame size and rounded down to the
    model's multiple.  lr: Adam's rate, divided by 10 from step `lr_drop_at * steps` on.
    flip_prob: probability of the mirror swap (flip both, swap L/R).
    supervision: "none" (self-supervised), "gt" (add the supervised term where frames have GT) or
    "sgbm" (add trusted SGBM disparities as proxy targets, computed once per pair: no labels needed)."""

    steps: int = field(default=3000, metadata={
        "help": "Step budget: every schedule follows the step, so a run is reproducible on any machine."})
    minutes: float | None = field(default=None, metadata={
        "help": "Optional wall-clock cap (0: none); a run it stops "
                "early warns and is marked stopped_early in the checkpoint."})
    batch_size: int = field(default=4, metadata={"help": "Pairs per step."})
    crop: tuple[int, int] = field(default=(160, 320), metadata={"help": "Random crop WIDTHxHEIGHT."})
    lr: float = field(default=1e-3, metadata={"help": "Adam learning rate."})
    lr_drop_at: float = 0.8
    flip_prob: float = 0.5
    supervision: str = field(default="none", metadata={
        "help": "gt: add a supervised term on frames with GT disparity; sgbm: add SGBM's left-right "
                "consistent disparities as proxy targets (no labels needed); none: self-supervised only."})
    seed: int = field(default=0, metadata={
        "help": "Seed of the weights, crops and flips: the same command gives bit-identical weights."})
    checkpoint_every: int = 50
    log_every: int = 10

    def __post_init__(self) -> None:
        if self.steps <= 0:
            raise StereoConfigError(f"steps must be positive, got {self.steps}")
        if self.minutes is not None and not self.minutes > 0:
            raise StereoConfigError(f"minutes must be positive, got {self.minutes}")
        if self.batch_size <= 0 or min(self.crop) <= 0:
            raise StereoConfigError(f"batch_size and crop must be positive, got {self.batch_size}, {self.crop}")
        if self.supervision not in ("none", "gt", "sgbm"):
            raise StereoConfigError(f"supervision must be 'none', 'gt' or 'sgbm', got {self.supervision!r}")
        if not (0 < self.lr and 0 < self.lr_drop_at <= 1 and 0 <= self.flip_prob <= 1):
            raise StereoConfigError(f"bad lr / lr_drop_at / flip_prob: {self.lr}, {self.lr_drop_at}, {self.flip_prob}")
        if self.checkpoint_every <= 0 or self.log_every <= 0:
            raise StereoConfigError("checkpoint_every and log_every must be positive")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@dataclass
class _State:
    step: int = 0
    elapsed: float = 0.0  # training seconds before this process (resume)


def _fit_crop(crop: tuple[int, int], size: tuple[int, int], m: int) -> tuple[int, int]:
    return tuple(max(m, (min(c, s) // m) * m) for c, s in zip(crop, size))  # type: ignore[return-value]


def _progress(cfg: TrainConfig, step: int) -> float:
    """Fraction of the step budget done before `step`, in [0, 1]: the clock of every schedule."""
    return min(1.0, step / cfg.steps)


def budget_record(cfg: TrainConfig, steps_done: int, stopped_early: bool) -> dict[str, Any]:
    """The checkpoint's `"budget"` entry: what was planned, what was done and why the run ended."""
    return {"steps": cfg.steps, "steps_done": steps_done, "minutes_cap": cfg.minutes,
            "stopped_early": stopped_early, "reason": "minutes" if stopped_early else "steps"}


def _append_log(path: Path, row: dict[str, Any]) -> None:
    new = not path.exists()
    with open(path, "a", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=_LOG_FIELDS, extrasaction="ignore", restval="")
        if new:
            writer.writeheader()
        writer.writerow(row)


def _trim_log(path: Path, step: int) -> None:
    """Drop log rows after `step` (written after the checkpoint a resumed run starts from)."""
    if path.exists():
        with open(path, newline="") as f:
            rows = [r for r in csv.DictReader(f) if int(r["step"]) <= step]
        path.unlink()
        for row in rows:
            _append_log(path, row)


def _setup(out: Path, cfg: TrainConfig, model_cfg: StereoNetConfig, resume: bool, init: Path | None,
           dev: torch.device, log: Callable[[str], None]) -> tuple[StereoNet, torch.optim.Optimizer, _State]:
    """A fresh model (random, or the weights of `init`) and optimizer, or both restored from
    out/last.pt (whose config wins; `init` is then ignored: the run already started from it)."""
    if not resume:
        (out / LOG).unlink(missing_ok=True)  # a fresh run starts a fresh log
        torch.manual_seed(cfg.seed)
        if init is None:
            model = build_model(model_cfg)
        else:
            model = load_init(init, model_cfg)
            log(f"starting from the weights of {init}")
        model.to(dev)
        return model, torch.optim.Adam(model.parameters(), lr=cfg.lr), _State()
    payload = read_checkpoint(out / LAST)
    model = build_model(StereoNetConfig.from_dict(payload["model_config"]))
    model.load_state_dict(payload["state_dict"])
    model.to(dev)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    opt.load_state_dict(payload["optimizer"])
    state = _State(int(payload["step"]), float(payload.get("elapsed_s", 0.0)))
    _trim_log(out / LOG, state.step)
    log(f"resuming from {out / LAST} at step {state.step}")
    return model, opt, state


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


def train(bank: PairBank, out: Path, cfg: TrainConfig, model_cfg: StereoNetConfig, loss_cfg: LossConfig,
          provenance: dict[str, Any], resume: bool = False, device: str | None = None,
          show_progress: bool = True, log: Callable[[str], None] = print,
          init: str | Path | None = None, warn: Callable[[str], None] = _warn) -> Path:
    """Train on `bank` into `out`; returns the path of the finished checkpoint (out/stereonet.pt).

    resume: continue from out/last.pt (its model config, optimizer, step and elapsed time win over
    the arguments).  init: a stereonet checkpoint to start from (its max_disparity and downsample
    must equal model_cfg's; CheckpointError otherwise).  When `cfg.minutes` ends the run before
    `cfg.steps`, `warn` is called and stereonet.pt records `budget.stopped_early`.
    Raises TrainingDiverged on a non-finite loss, leaving last.pt as it was.
    """
    out.mkdir(parents=True, exist_ok=True)
    dev = resolve_device(device)
    model, opt, state = _setup(out, cfg, model_cfg, resume, Path(init) if init else None, dev, log)
    amp = dev.type == "cuda"  # mixed precision only where it pays; CPU autocast is slower here
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    crop = _fit_crop(cfg.crop, bank.size, model.cfg.factor)
    gen = torch.Generator().manual_seed(cfg.seed + state.step)  # resumed runs draw fresh crops
    extra = {"train_config": cfg.to_dict(), "loss_config": loss_cfg.to_dict(), "provenance": provenance,
             "init": str(init) if init else None}
    t0 = time.monotonic()
    stopped_early = False

    def save(path: Path) -> None:
        save_checkpoint(path, model, step=state.step, elapsed_s=state.elapsed + time.monotonic() - t0,
                        optimizer=opt.state_dict(), budget=budget_record(cfg, state.step, stopped_early), **extra)

    bar = tqdm(total=cfg.steps, initial=state.step, desc="stereonet train", unit="step", disable=not show_progress)
    model.train()
    while state.step < cfg.steps:
        if cfg.minutes is not None and time.monotonic() - t0 >= cfg.minutes * 60:
            stopped_early = True
            break
        progress = _progress(cfg, state.step)
        lr = cfg.lr * (0.1 if progress >= cfg.lr_drop_at else 1.0)
        for group in opt.param_groups:
            group["lr"] = lr
        batch = {k: v.to(dev) for k, v in bank.sample(cfg.batch_size, crop, cfg.flip_prob, gen).items()}
        with torch.autocast(dev.type, enabled=amp):
            total, parts = compute_loss(model, batch, loss_cfg, progress)
        value = float(total.detach())
        if not math.isfinite(value):
            bar.close()
            raise TrainingDiverged(
                f"loss is {value} at step {state.step + 1} ({parts}); the last good checkpoint "
                f"{out / LAST} is kept" + ("" if (out / LAST).exists() else " (none written yet)")
            )
        opt.zero_grad(set_to_none=True)
        scaler.scale(total).backward()
        scaler.step(opt)
        scaler.update()
        state.step += 1
        bar.update(1)
        bar.set_postfix(loss=f"{value:.4f}")
        if state.step % cfg.log_every == 0:
            _append_log(out / LOG, {"step": state.step, "elapsed_s": round(state.elapsed + time.monotonic() - t0, 2),
                                    "lr": lr, "total": value, **parts})
        if state.step % cfg.checkpoint_every == 0:
            save(out / LAST)
    bar.close()
    save(out / LAST)
    save(out / FINAL)
    if stopped_early:
        warn(f"the {cfg.minutes:g}-minute cap stopped training after {state.step} of {cfg.steps} steps; "
             f"{out / FINAL} is under-trained (recorded as budget.stopped_early; rerun with --resume to finish)")
    log(f"trained {state.step} steps in {state.elapsed + time.monotonic() - t0:.0f} s -> {out / FINAL}")
    return out / FINAL
