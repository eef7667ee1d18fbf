"""The stereo network's training loop: streamed random crops (pipeline.depth.training_data), Adam, a step
budget (and an optional wall-clock cap), one process or several through torchrun.  In `pipeline`,
not `stereonet`, because it reads frames and writes files (the network, losses and objective it
drives are stereonet's compute on tensors).

Writes into `out/`: `last.pt` (atomic, every `checkpoint_every` steps: resumable), `stereonet.pt`
(only when the run ends: the finished model), `loss.csv` (one row per `log_every` steps).  The
folder is locked for the run (`.lock`); a folder that already holds a run is refused unless the
run is resumed (another program's run is named as such), and a run that refuses to start leaves no
--out it made.  A data worker's error reaches the user as the line it gives without workers
(`training_data.raise_carried`); a worker that dies (killed, out of memory) stops the run in one line.

Reproducible: every schedule (the lr drop, the cost-volume decay) is a function of the step, and
the batch of step s is drawn from a generator seeded by (seed, s, rank), so the same command with
the same seed and thread count gives the same checkpoint on a fast or a slow machine, with any
number of data workers, and a run resumed from last.pt (after kill -9 too) ends bit-identical to
one that was never stopped.  The wall-clock cap only decides whether the run ends early; when it
does, the run says so (a warning) and the checkpoint records it under `"budget"`.

Several processes (torchrun, DistributedDataParallel: nccl on GPUs, gloo on CPU) each draw their
own `batch_size` crops a step (rank r draws with (seed, s, r)); gradients are averaged, and only
rank 0 writes files.
"""

from __future__ import annotations

import contextlib
import csv
import math
import signal
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterator

import torch
from torch.utils.data import DataLoader
from tqdm import tqdm

from pipeline.base.distributed import DistContext, all_reduce_sum, cleanup_distributed, setup_distributed, wrap_model
from pipeline.base.errors import PipelineError, TrainingDiverged
from pipeline.base.fork_threads import one_opencv_thread
from pipeline.base.loader_faults import HAND_OVER_ERRORS, quiet_hand_over_thread, stop_loader, worker_death
from pipeline.depth.proxy_cache import ProxyCache
from pipeline.base.run_kind import refuse_other_runs
from pipeline.base.run_lock import hold_run_lock
from pipeline.depth.checkpoint import load_init, read_checkpoint, save_checkpoint
from pipeline.depth.proxy_cache_errors import check_cache_folder
from pipeline.depth.training_data import FrameSource, StereoBatches, raise_carried
from stereonet.config import StereoNetConfig
from stereonet.errors import StereoConfigError
from stereonet.model import StereoNet, build_model
from stereonet.objective import LossConfig, compute_loss

__all__ = ["TrainConfig", "TrainingDiverged", "StereoRunError", "train", "budget_record", "plan_crop",
           "LAST", "FINAL", "LOG", "LOCK"]

LAST, FINAL, LOG, LOCK = "last.pt", "stereonet.pt", "loss.csv", ".lock"
_LOG_FIELDS = ["step", "elapsed_s", "lr", "total", "photometric", "smoothness", "lr_consistency",
               "cost_volume", "supervised", "proxy", "candidate_ce"]
MAX_STEPS, MAX_BATCH, MAX_CROP_SIDE = 10_000_000, 1024, 8192
MIN_CROP_CELLS = 4  # a crop side spans at least this many cost-volume cells (smaller ones give NaN losses)


class StereoRunError(PipelineError, ValueError):
    """A stereo training run that cannot start as asked (a finished run in the way, --init with
    --resume, a crop or disparity range the frames cannot hold, too many unreadable frames)."""


@dataclass(frozen=True)
class TrainConfig:
    """steps: the budget.  minutes: an optional wall-clock cap of one invocation (None: no cap); a run
    it stops early is marked `stopped_early` in the checkpoint's `"budget"` entry.
    crop: (height, width) px of the random crops, clipped to the smallest frame and rounded down to
    the model's multiple (the crop used is recorded as `crop_used`).  lr: Adam's rate, divided by 10
    from step `lr_drop_at * steps` on.  flip_prob: probability of the mirror swap (flip both, swap L/R).
    supervision: "none" (self-supervised), "gt" (add the supervised term where frames have GT) or
    "sgbm" (add trusted SGBM disparities as proxy targets, computed when a frame is first sampled and
    cached: no labels needed).  workers: DataLoader processes that read frames and compute proxies
    (0: in the training process); the weights do not depend on it.  max_bad_frames: unreadable frames
    the run skips (each named in a warning) before it stops with their list."""

    steps: int = field(default=3000, metadata={
        "help": "Step budget: every schedule follows the step, so a run is reproducible on any machine."})
    minutes: float | None = field(default=None, metadata={
        "help": "Optional wall-clock cap (0: none); a run it stops "
                "early warns and is marked stopped_early in the checkpoint."})
    batch_size: int = field(default=4, metadata={"help": "Pairs per step (per process under torchrun)."})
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
    workers: int = field(default=2, metadata={
        "help": "Data loader processes reading frames and SGBM proxies (0: none); results do not depend on it."})
    max_bad_frames: int = 100

    def __post_init__(self) -> None:
        if not 0 < self.steps <= MAX_STEPS:
            raise StereoConfigError(f"steps must be in 1..{MAX_STEPS}, got {self.steps}")
        if self.minutes is not None and not self.minutes > 0:
            raise StereoConfigError(f"minutes must be positive, got {self.minutes}")
        if not 0 < self.batch_size <= MAX_BATCH:
            raise StereoConfigError(f"batch_size must be in 1..{MAX_BATCH}, got {self.batch_size}")
        if min(self.crop) <= 0:
            raise StereoConfigError(f"crop must be positive, got {self.crop[1]}x{self.crop[0]}")
        if self.supervision not in ("none", "gt", "sgbm"):
            raise StereoConfigError(f"supervision must be 'none', 'gt' or 'sgbm', got {self.supervision!r}")
        if not (0 < self.lr and 0 < self.lr_drop_at <= 1 and 0 <= self.flip_prob <= 1):
            raise StereoConfigError(f"bad lr / lr_drop_at / flip_prob: {self.lr}, {self.lr_drop_at}, {self.flip_prob}")
        if self.checkpoint_every <= 0 or self.log_every <= 0:
            raise StereoConfigError("checkpoint_every and log_every must be positive")
        if not 0 <= self.workers <= 64 or self.max_bad_frames < 0:
            raise StereoConfigError(f"workers must be in 0..64 and max_bad_frames >= 0, got "
                                    f"{self.workers}, {self.max_bad_frames}")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


@dataclass
class _State:
    step: int = 0
    elapsed: float = 0.0  # training seconds before this process (resume)


def plan_crop(crop: tuple[int, int], sizes: list[tuple[int, int]], factor: int) -> tuple[tuple[int, int], str | None]:
    """The crop (h, w) a run uses on frames of `sizes` [(H, W), ...]: `crop` clipped to the smallest
    frame and rounded down to a multiple of the model's `factor`; and a note when it differs from
    the one asked for.  StereoRunError when it would be below MIN_CROP_CELLS cells a side."""
    small = (min(h for h, _ in sizes), min(w for _, w in sizes))
    used = tuple((min(c, s) // factor) * factor for c, s in zip(crop, small))
    least = MIN_CROP_CELLS * factor
    if min(used) < least:
        raise StereoRunError(f"crop {crop[1]}x{crop[0]} (on frames of at least {small[1]}x{small[0]}) gives "
                             f"{used[1]}x{used[0]}; the network needs at least {least}x{least} px")
    note = None
    if used != tuple(crop):
        note = (f"crop {crop[1]}x{crop[0]} does not fit the smallest frame ({small[1]}x{small[0]}) in multiples of "
                f"{factor} px: using {used[1]}x{used[0]}")
    return used, note  # type: ignore[return-value]


def check_disparity_range(model_cfg: StereoNetConfig, sizes: list[tuple[int, int]]) -> None:
    """A disparity range of more than twice the narrowest frame's width matches nothing more (no
    pixel has such a match) while its cost volume grows with it: StereoRunError before any work."""
    width = min(w for _, w in sizes)
    if model_cfg.max_disparity > 2 * width:
        raise StereoRunError(f"max_disparity {model_cfg.max_disparity} px is more than twice the narrowest frame's "
                             f"width ({width} px); a match can be at most {width} px away")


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


def check_out(out: Path, resume: bool, init: Path | None) -> None:
    """Refuse what would silently lose or mix runs: a fresh run into a folder holding one, --init with
    --resume (the resumed run already started from its own init), --resume with nothing to resume."""
    if resume and init is not None:
        raise StereoRunError(f"--init {init} with --resume: a resumed run continues from {out / LAST} "
                             f"(which records its own start); drop --init, or start a fresh run in another --out")
    refuse_other_runs(out, "stereonet training run", StereoRunError)  # e.g. a qseg-train fit's last.pt
    held = [name for name in (LAST, FINAL) if (out / name).exists()]
    if resume and LAST not in held:
        raise StereoRunError(f"{out}: nothing to resume (no {LAST})")
    if not resume and held:
        raise StereoRunError(f"{out}: holds a stereonet run ({', '.join(held)}); pass --resume to continue it "
                             f"or choose another --out")


def _setup(out: Path, cfg: TrainConfig, model_cfg: StereoNetConfig, resume: bool, init: Path | None,
           dev: torch.device, log: Callable[[str], None]) -> tuple[StereoNet, torch.optim.Optimizer, _State]:
    """A fresh model (random, or the weights of `init`) and optimizer, or both restored from
    out/last.pt (whose config wins)."""
    if not resume:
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
    log(f"resuming from {out / LAST} at step {state.step}")
    return model, opt, state


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr)


def _worker_init(_worker_id: int) -> None:
    # Each data worker computes on one core: the training process keeps its own threads.  OpenCV's
    # one thread comes from the parent, set around the fork (`_batches`): setting it here can hang.
    torch.set_num_threads(1)
    # SIGTERM ends a worker at once, as it would any process: not the parent's handler it inherited
    # (pipeline.base.run_interrupt), which unwinds a run; the parent reports the death in one line.
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    quiet_hand_over_thread()


def _batches(source: FrameSource, cfg: TrainConfig, crop: tuple[int, int], start: int, rank: int,
             proxies: ProxyCache | None) -> Iterator[dict[str, Any]]:
    """The batches of steps start .. cfg.steps - 1, in order, read ahead by cfg.workers processes."""
    # In workers, errors travel as items (training_data.raise_carried), not as torch's re-raised text.
    data = StereoBatches(source, cfg.batch_size, crop, cfg.flip_prob, cfg.seed, rank, proxies, carry_errors=cfg.workers > 0)
    if cfg.workers == 0:
        return (data[s] for s in range(start, cfg.steps))
    loader = DataLoader(data, batch_size=None, sampler=range(start, cfg.steps), num_workers=cfg.workers,
                        worker_init_fn=_worker_init, prefetch_factor=2)
    with one_opencv_thread():  # iter() forks the workers
        return iter(loader)


class _BadFrameLog:
    """Unreadable frames met while streaming: each warned once; more than `cap` stops the run."""

    def __init__(self, cap: int, warn: Callable[[str], None]) -> None:
        self.cap, self.warn, self.seen = cap, warn, {}

    def add(self, skipped: list[tuple[str, str]]) -> None:
        for name, reason in skipped:
            if name not in self.seen:
                self.seen[name] = reason
                self.warn(f"skipped unreadable frame {name}: {reason}")
        if len(self.seen) > self.cap:
            listing = "; ".join(f"{n}: {r}" for n, r in list(self.seen.items())[:10])
            raise StereoRunError(f"{len(self.seen)} unreadable training frames (more than max_bad_frames="
                                 f"{self.cap}); first: {listing}")


def train(source: FrameSource, out: Path, cfg: TrainConfig, model_cfg: StereoNetConfig, loss_cfg: LossConfig,
          provenance: dict[str, Any], resume: bool = False, device: str | None = None,
          show_progress: bool = True, log: Callable[[str], None] = print,
          init: str | Path | None = None, warn: Callable[[str], None] = _warn,
          proxies: ProxyCache | None = None) -> Path | None:
    """Train on the frames of `source` into `out`; returns the path of the finished checkpoint
    (out/stereonet.pt; None on the ranks other than 0 of a torchrun job).

    resume: continue from out/last.pt (its model config, optimizer, step and elapsed time win over
    the arguments).  init: a stereonet checkpoint to start a fresh run from (its max_disparity and
    downsample must equal model_cfg's; CheckpointError otherwise).  proxies: where `--supervision
    sgbm` gets its targets (required for it).  When `cfg.minutes` ends the run before `cfg.steps`,
    `warn` is called and stereonet.pt records `budget.stopped_early`.
    Raises TrainingDiverged on a non-finite loss (last.pt kept as it was), StereoRunError for a run
    that cannot start as asked, RunLocked when another run holds `out`.
    Under torchrun (WORLD_SIZE > 1) every process calls this; only rank 0 writes.
    """
    init = Path(init) if init else None
    check_out(out, resume, init)
    if cfg.supervision == "sgbm" and proxies is None:
        raise StereoRunError("--supervision sgbm needs a proxy cache (ProxyCache)")
    if cfg.supervision == "gt" and source.gt_count() == 0:
        raise StereoRunError(f"--supervision gt, but none of the {len(source)} training frames has GT disparity")
    sizes = source.sizes()
    check_disparity_range(model_cfg, sizes)
    if cfg.supervision == "sgbm" and proxies is not None and proxies.directory is not None:
        check_cache_folder(proxies.directory)  # read-only, a dangling link, a full disk: now, not in a worker
    ctx = setup_distributed(device or "auto")
    try:
        return _run(source, out, cfg, model_cfg, loss_cfg, provenance, resume, init, proxies, ctx, sizes,
                    show_progress, log, warn)
    finally:
        if ctx.distributed:
            cleanup_distributed()


def _run(source: FrameSource, out: Path, cfg: TrainConfig, model_cfg: StereoNetConfig, loss_cfg: LossConfig,
         provenance: dict[str, Any], resume: bool, init: Path | None, proxies: ProxyCache | None,
         ctx: DistContext, sizes: list[tuple[int, int]], show_progress: bool, log: Callable[[str], None],
         warn: Callable[[str], None]) -> Path | None:
    writer = ctx.is_main
    if not writer:
        log = lambda s: None  # noqa: E731  (only rank 0 reports)
    created = [p for p in (out, *out.parents) if not p.exists()] if writer else []
    if writer:
        out.mkdir(parents=True, exist_ok=True)
    lock = hold_run_lock(out, LOCK, what="stereonet training run") if writer else contextlib.nullcontext()
    try:
        with lock:
            if writer and not resume:
                (out / LOG).unlink(missing_ok=True)  # a fresh run starts a fresh log
            model, opt, state = _setup(out, cfg, model_cfg, resume, init, ctx.device, log)
            if writer and resume:
                _trim_log(out / LOG, state.step)
            crop, note = plan_crop(cfg.crop, sizes, model.cfg.factor)
            if note and writer and state.step == 0:
                warn(note)
            return _loop(source, out, cfg, loss_cfg, provenance, model, opt, state, ctx, crop, init, proxies,
                         show_progress and writer, log, warn, sizes)
    finally:
        for path in created:  # a run that refused or failed before writing leaves no empty --out
            with contextlib.suppress(OSError):
                path.rmdir()


def _loop(source: FrameSource, out: Path, cfg: TrainConfig, loss_cfg: LossConfig, provenance: dict[str, Any],
          model: StereoNet, opt: torch.optim.Optimizer, state: _State, ctx: DistContext, crop: tuple[int, int],
          init: Path | None, proxies: ProxyCache | None, show_progress: bool, log: Callable[[str], None],
          warn: Callable[[str], None], sizes: list[tuple[int, int]]) -> Path | None:
    dev = ctx.device
    amp = dev.type == "cuda"  # mixed precision only where it pays; CPU autocast is slower here
    scaler = torch.amp.GradScaler("cuda", enabled=amp)
    net = wrap_model(model, ctx, find_unused=False)
    extra = {"train_config": cfg.to_dict(), "loss_config": loss_cfg.to_dict(), "provenance": provenance,
             "init": str(init) if init else None, "crop_used": list(crop),
             "frame_sizes": [list(s) for s in sizes], "world_size": ctx.world_size}
    t0 = time.monotonic()
    stopped_early = False
    bad = _BadFrameLog(cfg.max_bad_frames, warn)

    def save(path: Path) -> None:
        if ctx.is_main:
            save_checkpoint(path, model, step=state.step, elapsed_s=state.elapsed + time.monotonic() - t0,
                            optimizer=opt.state_dict(), budget=budget_record(cfg, state.step, stopped_early), **extra)

    bar = tqdm(total=cfg.steps, initial=state.step, desc="stereonet train", unit="step", disable=not show_progress)
    net.train()
    batches = _batches(source, cfg, crop, state.step, ctx.rank, proxies if cfg.supervision == "sgbm" else None)
    try:
        stopped_early = _steps(batches, cfg, loss_cfg, net, opt, scaler, state, ctx, out, bar, bad, t0, save)
    except (RuntimeError, *HAND_OVER_ERRORS) as exc:
        lost = worker_lost(exc, out, state.step, stop_loader(batches))
        if lost is None:
            raise
        bar.close()
        raise lost from None
    del batches  # stops the data workers
    bar.close()
    save(out / LAST)
    save(out / FINAL)
    if stopped_early:
        warn(f"the {cfg.minutes:g}-minute cap stopped training after {state.step} of {cfg.steps} steps; "
             f"{out / FINAL} is under-trained (recorded as budget.stopped_early; rerun with --resume to finish)")
    log(f"trained {state.step} steps in {state.elapsed + time.monotonic() - t0:.0f} s -> {out / FINAL}")
    return out / FINAL if ctx.is_main else None


def worker_lost(exc: BaseException, out: Path, step: int, workers: bool) -> StereoRunError | None:
    """The one line for a data worker that died (`pipeline.base.loader_faults`), else None."""
    died = worker_death(exc, workers)
    if died is None:
        return None
    kept = f"{out / LAST} is kept; --resume continues from it" if (out / LAST).exists() else "no checkpoint written yet"
    return StereoRunError(f"{out}: a data worker process died at step {step + 1} ({died}); killed, or out of "
                          f"memory? (lower --workers or --batch-size); {kept}")


def _steps(batches: Iterator[dict[str, Any]], cfg: TrainConfig, loss_cfg: LossConfig, net: torch.nn.Module,
           opt: torch.optim.Optimizer, scaler: torch.amp.GradScaler, state: _State, ctx: DistContext, out: Path,
           bar: tqdm, bad: _BadFrameLog, t0: float, save: Callable[[Path], None]) -> bool:
    """Train on `batches` to the step budget; True when the wall-clock cap stopped it first."""
    dev = ctx.device
    amp = dev.type == "cuda"
    for batch in batches:
        if cfg.minutes is not None and time.monotonic() - t0 >= cfg.minutes * 60:
            return True
        raise_carried(batch)
        bad.add(batch.pop("skipped"))
        progress = _progress(cfg, state.step)
        lr = cfg.lr * (0.1 if progress >= cfg.lr_drop_at else 1.0)
        for group in opt.param_groups:
            group["lr"] = lr
        batch = {k: v.to(dev) for k, v in batch.items()}
        with torch.autocast(dev.type, enabled=amp):
            total, parts = compute_loss(net, batch, loss_cfg, progress)
        value = float(total.detach())
        if ctx.distributed:  # every rank stops together, on the mean loss
            value = float(all_reduce_sum(torch.tensor([value], dtype=torch.float64).numpy(), ctx)[0]) / ctx.world_size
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
        if ctx.is_main and state.step % cfg.log_every == 0:
            _append_log(out / LOG, {"step": state.step, "elapsed_s": round(state.elapsed + time.monotonic() - t0, 2),
                                    "lr": lr, "total": value, **parts})
        if state.step % cfg.checkpoint_every == 0:
            save(out / LAST)
    return False
