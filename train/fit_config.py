"""The trainer's configuration: frozen dataclasses loaded from TOML plus `--set key=value` overrides.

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
import math
import sys
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on 3.10 only
    import tomli as tomllib

from train.config import ModelConfig
from train.errors import TrainConfigError

__all__ = ["TrainConfigError", "DataConfig", "OptimConfig", "RunConfig", "FitConfig", "load_fit_config",
           "parse_overrides"]

SCHEDULES = ("constant", "cosine", "step")
DEVICES = ("auto", "cpu", "cuda")


@dataclass(frozen=True)
class DataConfig:
    """Shard directories, splits, batching and augmentation.

    shards: one or more directories holding `index.json` (pipeline.shards layout).
    hflip: probability of a horizontal flip per training sample (0 disables it).
    jitter: strength of photometric jitter in [0, 1): brightness, contrast and saturation factors
        are drawn from [1 - jitter, 1 + jitter] (0 disables it).
    max_frames: use at most this many frames per split (0 = all); handy for quick runs.
    """

    shards: tuple[str, ...] = ()
    train_split: str = "train"
    val_split: str = "val"
    batch_size: int = 8
    num_workers: int = 2
    hflip: float = 0.5
    jitter: float = 0.2
    max_frames: int = 0

    def __post_init__(self) -> None:
        if isinstance(self.shards, str):  # `--set data.shards=DIR` gives one string
            object.__setattr__(self, "shards", (self.shards,))
        object.__setattr__(self, "shards", tuple(str(s) for s in self.shards))
        _check_finite(self, "data")
        _check(self.batch_size >= 1, "data.batch_size", self.batch_size, "must be >= 1")
        _check(self.num_workers >= 0, "data.num_workers", self.num_workers, "must be >= 0")
        _check(0.0 <= self.hflip <= 1.0, "data.hflip", self.hflip, "must be a probability in [0, 1]")
        _check(0.0 <= self.jitter < 1.0, "data.jitter", self.jitter, "must be in [0, 1)")
        _check(self.max_frames >= 0, "data.max_frames", self.max_frames, "must be >= 0")


@dataclass(frozen=True)
class OptimConfig:
    """AdamW with a warmup then `schedule` (constant, cosine to lr*min_lr_ratio, or step decay).

    lr: peak learning rate; warmup_steps: linear ramp from 0; grad_clip: max global grad norm
    (0 disables clipping); step_every / step_gamma: the `step` schedule's period (steps) and factor.
    The loss's per-level weights are part of the model config (model.level_weights).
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

    def __post_init__(self) -> None:
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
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
        _check(self.threads >= 0, "run.threads", self.threads, "must be >= 0 (0 = torch default)")
        _check(self.epochs >= 1, "run.epochs", self.epochs, "must be >= 1")
        _check(self.max_steps >= 0, "run.max_steps", self.max_steps, "must be >= 0")
        _check(self.device in DEVICES, "run.device", self.device, f"must be one of {DEVICES}")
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
        """Build from a nested dict {section: {key: value}}; unknown sections or keys raise TrainConfigError."""
        unknown = set(raw) - set(SECTIONS)
        if unknown:
            raise TrainConfigError(f"unknown config section(s) {sorted(unknown)}; known: {list(SECTIONS)}")
        return cls(**{name: _build_section(name, SECTIONS[name], raw.get(name, {})) for name in SECTIONS})


SECTIONS: dict[str, type] = {"data": DataConfig, "model": ModelConfig, "optim": OptimConfig, "run": RunConfig}


def _check(ok: bool, key: str, value: Any, cause: str) -> None:
    if not ok:
        raise TrainConfigError(f"{key}={value!r}: {cause}")


def _check_finite(config: Any, section: str) -> None:
    """Refuse inf/nan in any float field (or tuple of floats): comparisons with nan are all False,
    so the range checks alone would let it through."""
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        items = value if isinstance(value, tuple) else (value,)
        if any(isinstance(v, float) and not math.isfinite(v) for v in items):
            raise TrainConfigError(f"{section}.{f.name}={value!r}: must be finite")


def _coerce(key: str, value: Any, hint: Any) -> Any:
    """Convert a TOML/override value to the field's annotated type (lists -> tuples, int -> float)."""
    origin = typing.get_origin(hint)
    if origin is tuple:
        if isinstance(value, str):  # `--set model.decoder_channels=16,16,8`: each item is a TOML value
            value = [_parse_value(v.strip()) for v in value.split(",") if v.strip()]
        if not isinstance(value, (list, tuple)):
            value = [value]
        args = typing.get_args(hint)
        item = args[0] if args else Any
        return tuple(_coerce(key, v, item) for v in value)
    if hint is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if hint is bool and not isinstance(value, bool):
        raise TrainConfigError(f"{key}={value!r}: expected true or false")
    if hint in (int, float) and (isinstance(value, bool) or not isinstance(value, (int, float))):
        raise TrainConfigError(f"{key}={value!r}: expected a number ({hint.__name__})")
    if hint is int and isinstance(value, float):
        raise TrainConfigError(f"{key}={value!r}: expected an integer")
    if hint is float and not math.isfinite(value):  # inf/nan pass every range check below and poison training
        raise TrainConfigError(f"{key}={value!r}: must be a finite number")
    if hint is str and not isinstance(value, str):
        raise TrainConfigError(f"{key}={value!r}: expected a string")
    return value


def _build_section(name: str, cls: type, raw: dict[str, Any]) -> Any:
    if isinstance(raw, cls):
        return raw
    if not isinstance(raw, dict):
        raise TrainConfigError(f"[{name}] must be a table of key = value, got {raw!r}")
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(raw) - names
    if unknown:
        raise TrainConfigError(f"unknown key(s) {sorted(f'{name}.{k}' for k in unknown)}; "
                          f"[{name}] has {sorted(names)}")
    values = {k: _coerce(f"{name}.{k}", v, hints.get(k, Any)) for k, v in raw.items()}
    try:
        return cls(**values)
    except TrainConfigError:
        raise
    except (TypeError, ValueError) as exc:  # the model's own validation errors
        raise TrainConfigError(f"[{name}]: {exc}") from exc


def _parse_value(text: str) -> Any:
    """A TOML value (`3e-4`, `true`, `[1, 2]`, `"x"`), or the raw text as a string (`data/shards`)."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_overrides(items: typing.Iterable[str]) -> dict[str, dict[str, Any]]:
    """`["optim.lr=3e-4", "data.shards=d"]` -> `{"optim": {"lr": 0.0003}, "data": {"shards": "d"}}`."""
    out: dict[str, dict[str, Any]] = {}
    for item in items:
        key, sep, text = item.partition("=")
        section, dot, name = key.strip().partition(".")
        if not sep or not dot or not name:
            raise TrainConfigError(f"override {item!r}: expected SECTION.KEY=VALUE, e.g. optim.lr=3e-4")
        out.setdefault(section, {})[name] = _parse_value(text.strip())
    return out


def load_fit_config(path: str | Path | None = None, overrides: typing.Iterable[str] = ()) -> FitConfig:
    """Read a TOML file (optional), apply `SECTION.KEY=VALUE` overrides, validate, return FitConfig."""
    raw: dict[str, Any] = {}
    if path is not None:
        path = Path(path)
        try:
            raw = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise TrainConfigError(f"{path}: config file not found") from None
        except tomllib.TOMLDecodeError as exc:
            raise TrainConfigError(f"{path}: not valid TOML ({exc})") from None
    for section, values in parse_overrides(overrides).items():
        if not isinstance(raw.setdefault(section, {}), dict):
            raise TrainConfigError(f"[{section}] in {path} is not a table")
        raw[section].update(values)
    return FitConfig.from_dict(raw)
