"""The training loop of `qseg-train fit`: sparse or dense quadtree network on shards.

    fit(load_fit_config("run.toml"), Path("runs/a"))            # fresh run
    fit(config, Path("runs/a"), resume=True)                     # continue runs/a/last.pt exactly

Per step: AdamW, learning rate from `lr_at(step)` (linear warmup, then constant / cosine / step
over the horizon epochs * steps_per_epoch, so stopping early with run.max_steps and resuming does
not change the schedule), global-norm clipping, float16 autocast + grad scaling on CUDA.  Each
epoch ends with validation (teacher-forced loss and mIoU of the predicted structure) and an atomic
`last.pt`; `best.pt` keeps the best validation mIoU.  A run that stops inside an epoch
(run.max_steps) validates there too, so every run ends validated.  Validation runs on a fork of the
RNG, so it never changes what training draws (a resumed run stays bit-exact).

Numerics: the first non-finite training or validation loss stops the run with `TrainingDiverged`
naming the step, and a checkpoint is never written with a non-finite tensor (checked on every
save), so the checkpoints on disk are the last good ones.  Before the first step every shard is
checked against its index (size, sha256), and temporary files that a killed save left in OUT are
removed.  One run per OUT: rank 0 holds OUT/.lock for the whole run, and a second fit there is
refused naming the first (`pipeline.base.run_lock`).  Outputs in OUT: last.pt, best.pt, train.csv, val.csv, config.json, summary.json (+ tb/);
summary.json is strict JSON (a missing value is null, never NaN).
"""

from __future__ import annotations

import contextlib
import math
import shutil
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np
import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from pipeline.base.errors import CheckpointError, TrainingDiverged
from pipeline.base.io_utils import TMP_SUFFIX, atomic_path, atomic_write_text, canonical_json, json_safe
from pipeline.base.run_kind import refuse_other_runs
from pipeline.base.run_lock import RunLocked, hold_run_lock
from pipeline.base.tensor_checksum import non_finite_tensors
from train.checkpoint import load_checkpoint, load_model_weights, restore_rng, save_checkpoint
from train.data import Augment, Batch, ShardDataError, ShardDataset, collate
from train.dense_lite import DenseOutput, dense_lite_loss
from train.distributed import (DistContext, ResumableSampler, all_reduce_sum, cleanup_distributed,
                               gather_floats, setup_distributed, wrap_model)
from labels.metrics import CLASS_NAMES, confusion_matrix, iou_per_class, mean_iou
from train.class_weights import balance_weights, label_class_counts, loss_weights
from train.errors import TrainConfigError, TrainError
from train.evaluate import predict_maps
from train.fit_config import FitConfig, OptimConfig
from train.logs import RunLogger
from train.loss import quadtree_loss
from train.model import build_model
from train.resnet import load_encoder_weights
from train.shard_check import check_levels, check_shards_against_index

__all__ = ["fit", "lr_at", "TrainingDiverged", "LoaderFailed", "RESUMABLE_KEYS", "remove_stale_temp_files"]

# What a run writes into OUT (each through a temporary `.NAME.*.tmp` first).
ARTIFACTS = ("last.pt", "best.pt", "config.json", "summary.json")

# Keys that may differ between a run and its resumption without changing what is computed.
RESUMABLE_KEYS = {("run", "max_steps"), ("run", "log_every"), ("run", "checkpoint_every"),
                  ("run", "val_max_batches"), ("run", "threads"), ("run", "encoder_weights"),
                  ("model", "encoder_weights"), ("data", "num_workers")}


def _diverged(step: int, what: str, checkpoint: Path | None) -> TrainingDiverged:
    """The error for a loss, validation loss or weights that became NaN or infinite at `step`.

    `what` says which, e.g. "loss is nan"; `checkpoint` is the last (finite) checkpoint written.
    """
    kept = f"last good checkpoint {checkpoint}" if checkpoint else "no checkpoint written yet"
    return TrainingDiverged(f"{what} at step {step}: training stopped ({kept}); lower optim.lr or "
                            "raise optim.warmup_steps")


class LoaderFailed(TrainError, RuntimeError):
    """A DataLoader worker process died (killed, e.g. by the out-of-memory killer, or crashed)."""


@dataclass
class _State:
    step: int = 0
    epoch: int = 0
    batch_in_epoch: int = 0
    best_miou: float = -1.0


def lr_at(step: int, optim: OptimConfig, horizon: int) -> float:
    """Learning rate for optimizer step `step` (0-based) of a run of `horizon` steps."""
    if step < optim.warmup_steps:
        return optim.lr * (step + 1) / optim.warmup_steps
    if optim.schedule == "constant":
        return optim.lr
    if optim.schedule == "step":
        return optim.lr * optim.step_gamma ** (step // optim.step_every)
    span = max(1, horizon - optim.warmup_steps)
    t = min(1.0, (step - optim.warmup_steps) / span)
    low = optim.lr * optim.min_lr_ratio
    return low + 0.5 * (optim.lr - low) * (1.0 + math.cos(math.pi * t))


def _seed_everything(config: FitConfig) -> None:
    if config.run.threads:  # the user asked for it in this run's config; library code never does
        torch.set_num_threads(config.run.threads)
    torch.manual_seed(config.run.seed)
    if config.run.deterministic:
        torch.use_deterministic_algorithms(True, warn_only=True)
        torch.backends.cudnn.benchmark = False


def _datasets(config: FitConfig) -> tuple[ShardDataset, ShardDataset | None]:
    d = config.data
    check_shards_against_index(d.shards)  # before any frame is used: a replaced shard is refused
    train = ShardDataset(d.shards, d.train_split, Augment(d.hflip, d.jitter, d.scale_jitter), config.run.seed,
                         d.max_frames)
    try:
        val = ShardDataset(d.shards, d.val_split, None, config.run.seed, d.max_frames)
    except ShardDataError:
        val = None  # no validation frames: train anyway (_Run warns)
    return train, val


def _encoder_weights_file(config: FitConfig) -> str:
    """The torchvision ResNet file to start the encoder from: model.encoder_weights or (the older
    name) run.encoder_weights; "" for none.  Both set to different files is refused."""
    a, b = config.model.encoder_weights, config.run.encoder_weights
    if a and b and a != b:
        raise TrainConfigError(f"model.encoder_weights={a!r} and run.encoder_weights={b!r}: set one of them")
    return a or b


def _class_weights(config: FitConfig, train: ShardDataset) -> list[float] | None:
    """The loss's per-output weights (classes, then "mixed" at 1), or None for an unweighted loss:
    optim.class_weights as given, or optim.class_balance from the training labels' pixel counts."""
    o, classes = config.optim, config.model.num_classes
    if o.class_weights:
        if len(o.class_weights) != classes:
            raise TrainConfigError(f"optim.class_weights={list(o.class_weights)}: need {classes} values "
                                   f"(one per class of model.num_classes={classes})")
        return loss_weights(o.class_weights)
    if not o.class_balance:
        return None
    counts = label_class_counts((train.read_raw(i)[1] for i in range(len(train))), classes)
    return loss_weights(balance_weights(counts, o.class_balance, o.class_weight_max))


def _check_resumable(stored: dict, config: FitConfig, path: Path) -> None:
    now, default = config.to_dict(), FitConfig().to_dict()
    # A key the stored config lacks was added after it was written: it ran with that key's default.
    stored = {s: {**default.get(s, {}), **(sec if isinstance(sec, dict) else {})} for s, sec in stored.items()}
    diffs = [f"{s}.{k}: {stored.get(s, {}).get(k)!r} -> {v!r}" for s, sec in now.items() for k, v in sec.items()
             if (s, k) not in RESUMABLE_KEYS and _jsonish(stored.get(s, {}).get(k)) != _jsonish(v)]
    if diffs:
        raise CheckpointError(f"{path}: --resume with a different config ({'; '.join(diffs[:3])})")


def _jsonish(v):
    return list(v) if isinstance(v, tuple) else v


def _resume(out: Path, config: FitConfig, model, optimizer, scaler) -> _State:
    ckpt = load_checkpoint(out / "last.pt")
    _check_resumable(ckpt.config_dict, config, ckpt.path)
    load_model_weights(model, ckpt)
    optimizer.load_state_dict(ckpt.raw["optimizer"])
    if ckpt.raw.get("scaler"):
        scaler.load_state_dict(ckpt.raw["scaler"])
    restore_rng(ckpt)
    m = ckpt.raw.get("metrics", {})
    return _State(ckpt.step, int(ckpt.raw["epoch"]), int(ckpt.raw["batch_in_epoch"]), m.get("best_miou", -1.0))


def remove_stale_temp_files(out: Path) -> list[Path]:
    """Delete the `.last.pt.*.tmp`-style files a killed save left in `out` (a checkpoint's can be
    100+ MB); returns what was removed.  Only names this trainer writes are touched."""
    stale = [p for name in ARTIFACTS for p in out.glob(f".{name}.*{TMP_SUFFIX}") if p.is_file()]
    for p in stale:
        p.unlink()
    return stale


def _loader_failure(exc: RuntimeError, last_ckpt: Path | None) -> LoaderFailed | None:
    """LoaderFailed for torch's "DataLoader worker (pid X) is killed by signal" / "exited
    unexpectedly" errors (kill -9, the OOM killer), else None.  torch raises them from its SIGCHLD
    handler, so anywhere in the loop, not only where a batch is fetched."""
    if "DataLoader worker" not in str(exc):
        return None
    kept = f"--resume continues from {last_ckpt}" if last_ckpt else "no checkpoint written yet"
    return LoaderFailed(f"{str(exc).strip().splitlines()[0]}: out of memory? lower data.num_workers or "
                        f"data.batch_size ({kept})")


def _to_device(batch: Batch, device: torch.device) -> Batch:
    targets = [t._replace(coords=t.coords.to(device), value=t.value.to(device)) for t in batch.targets]
    return batch._replace(images=batch.images.to(device, non_blocking=True), targets=targets)


class _Run:
    """One fit() call's moving parts; methods are the loop's phases."""

    def __init__(self, config: FitConfig, out: Path, ctx: DistContext, progress: bool) -> None:
        self.config, self.out, self.ctx, self.progress = config, out, ctx, progress
        self.train_ds, self.val_ds = _datasets(config)
        self.sampler = ResumableSampler(self.train_ds, ctx, shuffle=True, seed=config.run.seed, drop_last=True)
        self.steps_per_epoch = self.sampler.num_samples // config.data.batch_size
        if self.steps_per_epoch == 0:
            raise ShardDataError(f"{len(self.train_ds)} training frames over {ctx.world_size} process(es) "
                                 f"is less than one batch of {config.data.batch_size}")
        check_levels(self.train_ds, config.data.shards, config.model.num_levels, "model.num_levels")
        if self.val_ds is None and ctx.is_main:
            print(f"warning: no {config.data.val_split!r} frames in the shards: no validation", file=sys.stderr)
        self.horizon = config.run.epochs * self.steps_per_epoch
        self.stop_at = min(self.horizon, config.run.max_steps or self.horizon)
        self.model = build_model(config.model)
        weights_file = _encoder_weights_file(config)
        if weights_file:  # a resumed run then overwrites them with its own weights
            load_encoder_weights(self.model, weights_file)
        self.model = self.model.to(ctx.device)
        self.net = wrap_model(self.model, ctx, find_unused=getattr(config.model, "arch", "") == "sparse")
        self.optimizer = torch.optim.AdamW(self.model.parameters(), lr=config.optim.lr,
                                           betas=config.optim.betas, weight_decay=config.optim.weight_decay)
        self.amp = config.run.amp and ctx.device.type == "cuda"
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.amp)
        self.weights = list(config.model.level_weights)
        self.class_weights = _class_weights(config, self.train_ds)  # None: unweighted
        if self.class_weights is not None and ctx.is_main:
            print("class weights (ground, close, middle, far): "
                  + ", ".join(f"{w:.3f}" for w in self.class_weights[:-1]), file=sys.stderr)
        self.logger = RunLogger(out, False)  # the real one once OUT is locked (fit)
        self.state = _State()
        self.last_ckpt: Path | None = None
        self.t0 = time.perf_counter()

    def loader(self, dataset, sampler) -> DataLoader:
        workers = self.config.data.num_workers
        return DataLoader(dataset, batch_size=self.config.data.batch_size, sampler=sampler, collate_fn=collate,
                          num_workers=workers, pin_memory=self.ctx.device.type == "cuda",
                          drop_last=sampler is self.sampler, persistent_workers=False)

    def forward_loss(self, batch: Batch):
        with torch.autocast(self.ctx.device.type, dtype=torch.float16, enabled=self.amp):
            output = self.net(batch.images, batch.targets)
            if isinstance(output, DenseOutput):  # dense-lite: plain pixel cross-entropy, no levels
                weighted = () if self.class_weights is None else (self.class_weights,)
                total, per_level = dense_lite_loss(output, batch.labels, *weighted)
            else:
                weighted = () if self.class_weights is None else (self.class_weights,)
                total, per_level = quadtree_loss(output, batch.targets, self.weights, *weighted)
        return total, per_level

    def train_step(self, batch: Batch) -> dict:
        s, opt = self.state, self.optimizer
        lr = lr_at(s.step, self.config.optim, self.horizon)
        for group in opt.param_groups:
            group["lr"] = lr
        total, per_level = self.forward_loss(batch)
        bad = float(not torch.isfinite(total.detach()).item())
        if all_reduce_sum(np.array([bad]), self.ctx)[0] > 0:  # every rank stops together
            raise _diverged(s.step + 1, f"loss is {float(total.detach())}", self.last_ckpt)
        opt.zero_grad(set_to_none=True)
        self.scaler.scale(total).backward()
        self.scaler.unscale_(opt)
        clip = self.config.optim.grad_clip
        norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), clip if clip > 0 else float("inf"))
        self.scaler.step(opt)
        self.scaler.update()
        s.step += 1
        s.batch_in_epoch += 1
        row = {"step": s.step, "epoch": s.epoch, "lr": lr, "loss": float(total.detach()),
               "grad_norm": float(norm)}
        row.update({f"loss_q{t.level}": float(v) for t, v in zip(batch.targets, per_level.detach().tolist())})
        return row

    def save(self, name: str = "last.pt") -> None:
        s = self.state
        # Every rank checks its own copy, so that all of them stop together (DDP keeps them equal).
        bad = non_finite_tensors({"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict()})
        if all_reduce_sum(np.array([float(bool(bad))]), self.ctx)[0] > 0:
            raise _diverged(s.step, f"non-finite values in {', '.join(bad) or 'another rank'}",
                                   self.last_ckpt)
        if not self.ctx.is_main:
            return
        self.last_ckpt = save_checkpoint(
            self.out / name, config=self.config.to_dict(), model=self.model, optimizer=self.optimizer,
            scaler=self.scaler if self.amp else None, step=s.step, epoch=s.epoch,
            batch_in_epoch=s.batch_in_epoch, metrics={"best_miou": s.best_miou})

    def validate(self) -> dict:
        """The validation row; on a fork of the RNG (the loader draws a seed), so that validating
        more or less often never changes training.  A non-finite loss raises TrainingDiverged."""
        if self.val_ds is None:
            return {}
        cuda = [self.ctx.device] if self.ctx.device.type == "cuda" else []
        with torch.random.fork_rng(devices=cuda):
            row = self._validate()
        if not math.isfinite(row["val_loss"]):
            raise _diverged(self.state.step, f"validation loss is {row['val_loss']}", self.last_ckpt)
        return row

    @torch.no_grad()
    def _validate(self) -> dict:
        self.model.eval()
        sampler = ResumableSampler(self.val_ds, self.ctx, shuffle=False, seed=0)
        conf = np.zeros((5, 4), dtype=np.int64)
        loss_sum, n = 0.0, 0
        for k, batch in enumerate(self.loader(self.val_ds, sampler)):
            if self.config.run.val_max_batches and k >= self.config.run.val_max_batches:
                break
            batch = _to_device(batch, self.ctx.device)
            total, _ = self.forward_loss(batch)
            loss_sum, n = loss_sum + float(total) * len(batch.frame_ids), n + len(batch.frame_ids)
            pred, _ = predict_maps(self.model, batch.images, None, self.amp)
            conf += confusion_matrix(pred, batch.labels.numpy())
        self.model.train()
        conf = all_reduce_sum(conf, self.ctx)
        loss_sum, n = all_reduce_sum(np.array([loss_sum, n]), self.ctx)
        iou = iou_per_class(conf)
        row = {"step": self.state.step, "epoch": self.state.epoch, "val_loss": loss_sum / max(n, 1),
               "val_miou": mean_iou(conf)}
        row.update({f"iou_{c}": float(v) for c, v in zip(CLASS_NAMES, iou)})
        return row

    def run_epoch(self) -> bool:
        """Train to the end of the epoch or to `stop_at`; True if the run should stop."""
        s, bs = self.state, self.config.data.batch_size
        self.sampler.set_epoch(s.epoch)
        self.sampler.set_start(s.batch_in_epoch * bs)
        todo = min(self.steps_per_epoch - s.batch_in_epoch, self.stop_at - s.step)
        bar = tqdm(total=todo, desc=f"epoch {s.epoch + 1}/{self.config.run.epochs}", unit="step",
                   disable=not (self.progress and self.ctx.is_main), leave=False)
        every = self.config.run.checkpoint_every
        t_ready = time.perf_counter()
        for batch in self.loader(self.train_ds, self.sampler):
            if s.step >= self.stop_at:
                break
            t_batch = time.perf_counter()
            row = self.train_step(_to_device(batch, self.ctx.device))
            t_done = time.perf_counter()  # data_wait_s > 0 means the loader kept the model waiting
            row.update(data_wait_s=t_batch - t_ready, step_s=t_done - t_batch)
            t_ready = t_done
            bar.update(1)
            bar.set_postfix(loss=f"{row['loss']:.4f}", lr=f"{row['lr']:.2e}")
            if s.step % self.config.run.log_every == 0 or s.step == self.stop_at:
                row["elapsed_s"] = time.perf_counter() - self.t0
                self.logger.log("train", row)
            if every and s.step % every == 0:
                self.save()
        bar.close()
        epoch_done = s.batch_in_epoch >= self.steps_per_epoch
        if epoch_done or s.step >= self.stop_at:
            self.validate_and_save(epoch_done)
        else:
            self.save()
        return s.step >= self.stop_at

    def validate_and_save(self, epoch_done: bool) -> None:
        """Validate, write last.pt, and best.pt when the mIoU improved: at the end of every epoch and
        at the run's last step (run.max_steps inside an epoch: last.pt then resumes from that batch)."""
        s = self.state
        row = self.validate()
        if epoch_done:
            s.epoch, s.batch_in_epoch = s.epoch + 1, 0
        improved = bool(row) and row["val_miou"] > s.best_miou
        if improved:
            s.best_miou = row["val_miou"]
        self.save()
        if row:
            self.logger.log("val", row)
            if self.ctx.is_main:
                where = f"epoch {s.epoch}" if epoch_done else (
                    f"epoch {s.epoch + 1} ({s.batch_in_epoch}/{self.steps_per_epoch} steps)")
                tqdm.write(f"{where} step {s.step}: val loss {row['val_loss']:.4f} "
                           f"mIoU {100 * row['val_miou']:.1f}%", file=sys.stderr)
        if improved and self.ctx.is_main:
            with atomic_path(self.out / "best.pt") as tmp:
                shutil.copyfile(self.out / "last.pt", tmp)
        self.last_val = row

    def summary(self) -> dict:
        params = [p.detach().double() for p in self.model.parameters()]
        checksum = [float(sum(p.sum() for p in params)), float(sum((p * p).sum() for p in params))]
        ranks = gather_floats(checksum, self.ctx)
        best = self.state.best_miou if self.state.best_miou >= 0 else None  # None: never validated
        return {"step": self.state.step, "epoch": self.state.epoch, "best_val_miou": best,
                "last_val": getattr(self, "last_val", {}), "train_frames": len(self.train_ds),
                "val_frames": len(self.val_ds) if self.val_ds is not None else 0,
                "world_size": self.ctx.world_size, "rank_weight_checksums": ranks, "rank": self.ctx.rank,
                "seconds": time.perf_counter() - self.t0}


def _prepare_out(out: Path, config: FitConfig) -> None:
    """Create OUT, remove what an interrupted save left there, write config.json."""
    stale = remove_stale_temp_files(out) if out.is_dir() else []
    if stale:
        print(f"removed {len(stale)} temporary file(s) left in {out} by an interrupted save", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "config.json", canonical_json(config.to_dict()) + "\n")


def fit(config: FitConfig, out: str | Path, resume: bool = False, progress: bool = True) -> dict:
    """Train per `config`, writing to `out`; returns the summary dict (also in out/summary.json)."""
    out = Path(out)
    ctx = setup_distributed(config.run.device)
    try:
        _seed_everything(config)
        run = _Run(config, out, ctx, progress)
        with _out_lock(out, ctx):
            return _fit_locked(run, config, out, ctx, resume)
    finally:
        cleanup_distributed()


@contextlib.contextmanager
def _out_lock(out: Path, ctx: DistContext) -> Iterator[None]:
    """One run per OUT: rank 0 holds OUT/.lock (`pipeline.base.run_lock`) for the whole run, so a second
    fit (or resume) into the same folder is refused naming the first instead of writing the same
    files; a folder this call created is removed again if the run fails before writing into it."""
    if not ctx.is_main:
        yield
        return
    created = [p for p in (out, *out.parents) if not p.exists()]
    out.mkdir(parents=True, exist_ok=True)
    try:
        with hold_run_lock(out, what="qseg-train fit"):
            yield
    except RunLocked as err:
        raise CheckpointError(str(err)) from None
    finally:
        for path in created:  # deepest first; only while empty
            with contextlib.suppress(OSError):
                path.rmdir()


def _fit_locked(run: "_Run", config: FitConfig, out: Path, ctx: DistContext, resume: bool) -> dict:
    """fit() once OUT is locked."""
    refuse_other_runs(out, "qseg-train fit run", CheckpointError)  # e.g. a stereonet run's last.pt
    if resume:
        run.state = _resume(out, config, run.model, run.optimizer, run.scaler)
    elif (out / "last.pt").exists():  # every rank checks, so that all of them stop
        raise CheckpointError(f"{out / 'last.pt'} exists: pass --resume to continue it, or another --out")
    if ctx.is_main:
        _prepare_out(out, config)
    run.logger = RunLogger(out, ctx.is_main)
    run.model.train()
    try:
        while run.state.step < run.stop_at and run.state.epoch < config.run.epochs and not run.run_epoch():
            pass
    except RuntimeError as exc:
        failure = _loader_failure(exc, run.last_ckpt)
        if failure is None:
            raise
        raise failure from None
    summary = run.summary()
    if ctx.is_main:
        atomic_write_text(out / "summary.json", canonical_json(json_safe(summary)) + "\n")
    run.logger.close()
    return summary
