"""The trainer's configuration: frozen dataclasses loaded from TOML plus `--set key=value` overrides.

The generic TOML / `--set` machinery (value parsing, typing, unknown keys) is
`pipeline.base.config_overrides`, shared with `qseg-pipeline labels`; this module holds the trainer's sections.

A run is described by four sections, each a frozen dataclass validated on construction:

    [data]   where the shards are and how samples are augmented      (DataConfig)
    [model]  the network (train.config.ModelConfig, owned by the model code)
    [optim]  optimizer, schedule, clipping, loss weights              (OptimConfig)
    [run]    epochs/steps, seed, device, precision, logging cadence   (RunConfig)

Example file (every key optional except data.shards):

    [data]
    shards = ["data/shards"]
    batch_size = 8
    [model]
    arch = "sparse"
    [optim]
    lr = 1e-3
    [run]
    epochs = 20

`load_fit_config("run.toml", ["optim.lr=3e-4", "data.shards=other/"])` gives the merged config.
The whole config round-trips through `FitConfig.to_dict()` / `FitConfig.from_dict()` (checkpoints
store it that way so a model can be rebuilt with no flags).
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.base.config_overrides import build_section, check_sections, non_finite_field, read_sections
from pipeline.base.devices import DEVICE_HELP, is_device_name
from train.config import ModelConfig
from train.errors import TrainConfigError

__all__ = ["TrainConfigError", "DataConfig", "OptimConfig", "RunConfig", "FitConfig", "load_fit_config"]

SCHEDULES = ("constant", "cosine", "step")
# Bounds of the size-like fields (each a process or a batch held in memory at once).
MAX_BATCH_SIZE = 4096
MAX_NUM_WORKERS = 256
MAX_THREADS = 1024


@dataclass(frozen=True)
class DataConfig:
    """Shard directories, splits, batching and augmentation.

    shards: one or more directories holding `index.json` (pipeline.shards.store layout).
    hflip: probability of a horizontal flip per training sample (0 disables it).
    jitter: strength of photometric jitter in [0, 1): brightness, contrast and saturation factors
        are drawn from [1 - jitter, 1 + jitter] (0 disables it).
    scale_jitter: zoom each training sample by a factor in [1, 1 + scale_jitter] and crop its size back
        out at a random offset (train.augment_geometry; 0 disables it; a fixed-rig camera wants it small).
    max_frames: use at most this many frames per split (0 = all); handy for quick runs.
    """

    shards: tuple[str, ...] = ()
    train_split: str = "train"
    val_split: str = "val"
    batch_size: int = 8
    num_workers: int = 2
    hflip: float = 0.5
    jitter: float = 0.2
    scale_jitter: float = 0.0
    max_frames: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.shards, str):  # `--set data.shards=DIR` gives one string
            object.__setattr__(self, "shards", (self.shards,))
        object.__setattr__(self, "shards", tuple(str(s) for s in self.shards))
        _check_finite(self, "data")
        _check(1 <= self.batch_size <= MAX_BATCH_SIZE, "data.batch_size", self.batch_size,
               f"must be within 1..{MAX_BATCH_SIZE}")
        _check(0 <= self.num_workers <= MAX_NUM_WORKERS, "data.num_workers", self.num_workers,
               f"must be within 0..{MAX_NUM_WORKERS}")
        _check(0.0 <= self.hflip <= 1.0, "data.hflip", self.hflip, "must be a probability in [0, 1]")
        _check(0.0 <= self.jitter < 1.0, "data.jitter", self.jitter, "must be in [0, 1)")
        _check(0.0 <= self.scale_jitter <= 1.0, "data.scale_jitter", self.scale_jitter, "must be in [0, 1]")
        _check(self.max_frames >= 0, "data.max_frames", self.max_frames, "must be >= 0")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with a warmup then `schedule` (constant, cosine to lr*min_lr_ratio, or step decay).

    lr: peak learning rate; warmup_steps: linear ramp from 0; grad_clip: max global grad norm
    (0 disables clipping); step_every / step_gamma: the `step` schedule's period (steps) and factor.
    The loss's per-level weights are part of the model config (model.level_weights).
    class_weights: per-class weights of the cross-entropy, one per leaf class (ground, close, middle,
        far; the quadtree's "mixed" output keeps weight 1); () = unweighted.
    class_balance: 0 = off; p > 0 = weights (frequency / mean frequency) ** -p from the training
        labels' pixel counts (train.class_weights; 0.5 = inverse square root), capped at
        class_weight_max.  Keeps a rare class (close) from being ignored.  Not with class_weights.
    """

    lr: float = 1e-3
    weight_decay: float = 1e-4
    betas: tuple[float, float] = (0.9, 0.999)
    schedule: str = "cosine"
    warmup_steps: int = 0
    min_lr_ratio: float = 0.01
    step_every: int = 1000
    step_gamma: float = 0.1
    grad_clip: float = 1.0
    class_weights: tuple[float, ...] = ()
    class_balance: float = 0.0
    class_weight_max: float = 10.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        if isinstance(self.class_weights, (int, float)):
            object.__setattr__(self, "class_weights", (self.class_weights,))
        object.__setattr__(self, "class_weights", tuple(float(w) for w in self.class_weights))
        _check_finite(self, "optim")
        _check(self.lr > 0, "optim.lr", self.lr, "must be > 0")
        _check(self.weight_decay >= 0, "optim.weight_decay", self.weight_decay, "must be >= 0")
        _check(len(self.betas) == 2 and all(0 <= b < 1 for b in self.betas), "optim.betas", self.betas,
               "must be two numbers in [0, 1)")
        _check(self.schedule in SCHEDULES, "optim.schedule", self.schedule, f"must be one of {SCHEDULES}")
        _check(self.warmup_steps >= 0, "optim.warmup_steps", self.warmup_steps, "must be >= 0")
        _check(0 <= self.min_lr_ratio <= 1, "optim.min_lr_ratio", self.min_lr_ratio, "must be in [0, 1]")
        _check(self.step_every >= 1, "optim.step_every", self.step_every, "must be >= 1")
        _check(0 < self.step_gamma <= 1, "optim.step_gamma", self.step_gamma, "must be in (0, 1]")
        _check(self.grad_clip >= 0, "optim.grad_clip", self.grad_clip, "must be >= 0 (0 = off)")
        _check(all(w >= 0 for w in self.class_weights) and (not self.class_weights or max(self.class_weights) > 0),
               "optim.class_weights", list(self.class_weights), "must be non-negative, not all 0")
        _check(0 <= self.class_balance <= 4, "optim.class_balance", self.class_balance, "must be within 0..4")
        _check(self.class_weight_max >= 1, "optim.class_weight_max", self.class_weight_max, "must be >= 1")
        _check(not (self.class_weights and self.class_balance), "optim.class_balance", self.class_balance,
               "cannot be combined with optim.class_weights (set one of them)")


@dataclass(frozen=True)
class RunConfig:
    """How long and where to train, and how often to log and checkpoint.

    max_steps: stop after this many optimizer steps in total (0 = run all `epochs`).
    checkpoint_every: also write `last.pt` every this many steps (0 = at the end of each epoch only).
    deterministic: ask torch for deterministic kernels (CPU runs are then bit-reproducible).
    amp: mixed precision (float16 autocast + grad scaling); only ever used on CUDA.
    threads: torch CPU threads for this run (0 = torch's default); 1 is fastest on a loaded machine.
    encoder_weights: a local torchvision ResNet state-dict file to start the encoder from
        ("" = random initialisation; nothing is ever downloaded).
    """

    epochs: int = 10
    max_steps: int = 0
    seed: int = 0
    device: str = "auto"
    amp: bool = True
    deterministic: bool = False
    log_every: int = 10
    checkpoint_every: int = 0
    val_max_batches: int = 0
    threads: int = 0
    encoder_weights: str = ""

    def __post_init__(self) -> None:
        _check(0 <= self.threads <= MAX_THREADS, "run.threads", self.threads,
               f"must be within 0..{MAX_THREADS} (0 = torch default)")
        _check(self.epochs >= 1, "run.epochs", self.epochs, "must be >= 1")
        _check(self.max_steps >= 0, "run.max_steps", self.max_steps, "must be >= 0")
        _check(is_device_name(self.device), "run.device", self.device, f"must be {DEVICE_HELP}")
        _check(self.log_every >= 1, "run.log_every", self.log_every, "must be >= 1")
        _check(self.checkpoint_every >= 0, "run.checkpoint_every", self.checkpoint_every, "must be >= 0")
        _check(self.val_max_batches >= 0, "run.val_max_batches", self.val_max_batches, "must be >= 0")


@dataclass(frozen=True)
class FitConfig:
    """Everything `qseg-train fit` needs; stored in every checkpoint."""

    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    run: RunConfig = field(default_factory=RunConfig)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able nested dict (tuples become lists)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, raw: dict[str, Any]) -> "FitConfig":
        """Build from a nested dict {section: {key: value}}; unknown sections or keys raise ConfigFileError,
        values out of range TrainConfigError."""
        check_sections(raw, SECTIONS)
        return cls(**{name: build_section(name, SECTIONS[name], raw.get(name, {})) for name in SECTIONS})


SECTIONS: dict[str, type] = {"data": DataConfig, "model": ModelConfig, "optim": OptimConfig, "run": RunConfig}


def _check(ok: bool, key: str, value: Any, cause: str) -> None:
    if not ok:
        raise TrainConfigError(f"{key}={value!r}: {cause}")


def _check_finite(config: Any, section: str) -> None:
    """Refuse inf/nan in any float field (or tuple of floats) of a section."""
    name = non_finite_field(config)
    if name is not None:
        raise TrainConfigError(f"{section}.{name}={getattr(config, name)!r}: must be finite")


def load_fit_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> FitConfig:
    """Read a TOML file (optional), apply `SECTION.KEY=VALUE` overrides, validate, return FitConfig."""
    return FitConfig.from_dict(read_sections(path, overrides))
