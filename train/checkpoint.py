"""Trainer checkpoints: atomic writes, `torch.load(weights_only=True)` reads, clear errors.

A checkpoint is a plain dict of tensors and JSON-able values (so the safe loader accepts it):
    format         "qseg-train-checkpoint"        format_version  1
    qseg_version   pipeline.__version__           config    FitConfig.to_dict() as canonical JSON
    config_hash    sha256 of that JSON
    state_dict     model state_dict (unwrapped from DDP)
    optimizer      optimizer state_dict           scaler    GradScaler state_dict ({} without AMP)
    step           optimizer steps done           epoch     current epoch (0-based)
    batch_in_epoch batches of `epoch` already consumed (resume skips them)
    rng            {"torch": ByteTensor, "cuda": [ByteTensor, ...]}
    metrics        last logged values (floats), e.g. {"loss": ..., "val_miou": ...}
    tensor_sha256  pipeline.base.tensor_checksum over every tensor above, verified by load_checkpoint
No checkpoint holding a nan/inf weight or optimizer moment is ever written (NonFiniteCheckpoint), and
one holding a nan/inf weight is refused on load (an edited file whose checksum was recomputed).
The header (format, format_version, qseg_version, state_dict, tensor_sha256) is the one both trainers
share (pipeline.base.checkpoint_header); checkpoints written before it was shared (keys `version`, `model`)
still load.  Checkpoints written before tensor_sha256 existed load too, unverified, with a warning.
The config alone rebuilds the model: `build_model(load_checkpoint(p).fit_config().model)`.
"""

from __future__ import annotations

import json
import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from pipeline.base.checkpoint_header import WEIGHTS_KEY, checkpoint_header, read_header, upgrade_keys
from pipeline.base.errors import CheckpointError
from pipeline.base.distributed import unwrap
from pipeline.base.io_utils import atomic_path, canonical_json, config_hash, first_sentence
from pipeline.base.tensor_checksum import (
    CHECKSUM_KEY, check_checkpoint_tensors, check_finite_weights, non_finite_tensors, tensor_checksum,
)
from train.errors import TrainError

__all__ = ["CheckpointError", "NonFiniteCheckpoint", "Checkpoint", "save_checkpoint", "load_checkpoint",
           "load_model_weights", "restore_rng"]

FORMAT = "qseg-train-checkpoint"
VERSION = 1
_REQUIRED = ("config", WEIGHTS_KEY, "step", "epoch", "batch_in_epoch")  # besides the header


class NonFiniteCheckpoint(CheckpointError, TrainError):
    """Refused to save: the model or optimizer holds nan/inf (the run diverged); `.names` lists them."""

    def __init__(self, path: Path, names: list[str]) -> None:
        super().__init__(f"{path}: not saved, non-finite values in {', '.join(names)}")
        self.names = names


@dataclass(frozen=True)
class Checkpoint:
    path: Path
    raw: dict[str, Any]

    @property
    def step(self) -> int:
        return int(self.raw["step"])

    @property
    def config_dict(self) -> dict[str, Any]:
        return json.loads(self.raw["config"])

    def fit_config(self):
        """The FitConfig the run was started with."""
        from train.fit_config import FitConfig  # local: fit_config imports the model config

        return FitConfig.from_dict(self.config_dict)


def save_checkpoint(path: str | Path, *, config: dict, model: torch.nn.Module, optimizer=None, scaler=None,
                    step: int, epoch: int, batch_in_epoch: int, metrics: dict | None = None) -> Path:
    """Write the checkpoint atomically (temp file + rename), so a crash never leaves half a file."""
    path = Path(path)
    text = canonical_json(config)
    rng = {"torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        rng["cuda"] = torch.cuda.get_rng_state_all()
    raw = {
        **checkpoint_header(FORMAT, VERSION),
        "config": text, "config_hash": config_hash(config),
        WEIGHTS_KEY: unwrap(model).state_dict(),
        "optimizer": optimizer.state_dict() if optimizer is not None else {},
        "scaler": scaler.state_dict() if scaler is not None else {},
        "step": int(step), "epoch": int(epoch), "batch_in_epoch": int(batch_in_epoch),
        "rng": rng, "metrics": {k: float(v) for k, v in (metrics or {}).items()},
    }
    bad = non_finite_tensors({"model": raw[WEIGHTS_KEY], "optimizer": raw["optimizer"]})
    if bad:
        raise NonFiniteCheckpoint(path, bad)
    raw[CHECKSUM_KEY] = tensor_checksum(raw)
    try:
        with atomic_path(path) as tmp:
            torch.save(raw, tmp)
    except (OSError, RuntimeError) as exc:  # torch reports a full disk as RuntimeError "file write failed"
        raise CheckpointError(f"{path}: cannot write checkpoint ({_write_cause(exc)})") from None
    return path


def _write_cause(exc: BaseException) -> str:
    """The useful cause of a failed torch.save: the OSError's text if one is in the chain, else a
    plain reading of torch's "[enforce fail ...] file write failed" / "unexpected pos" messages."""
    chain, seen = [], exc
    while seen is not None and len(chain) < 8:
        chain.append(seen)
        seen = seen.__cause__ or seen.__context__
    for e in chain:
        if isinstance(e, OSError) and e.strerror:
            return e.strerror
    if any("write failed" in str(e) or "unexpected pos" in str(e) for e in chain):
        return "write failed: disk full or file system error"
    return first_sentence(exc)


def load_checkpoint(path: str | Path) -> Checkpoint:
    """Read and check a checkpoint on CPU with the safe (weights-only) unpickler."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, OSError) as exc:
        raise CheckpointError(f"{path}: unreadable checkpoint, truncated or not a torch file "
                              f"({first_sentence(exc)})") from None
    read_header(raw, path, FORMAT, VERSION, "qseg-train", CheckpointError)
    check_checkpoint_tensors(raw, path, CheckpointError)  # over the keys as stored
    raw = upgrade_keys(raw)
    missing = [k for k in _REQUIRED if k not in raw]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    check_finite_weights(raw[WEIGHTS_KEY], path, CheckpointError)  # fit --resume, eval and predict alike
    return Checkpoint(path, raw)


def load_model_weights(model: torch.nn.Module, ckpt: Checkpoint) -> None:
    """Load the weights strictly; a mismatch names the first missing/unexpected/mis-shaped keys."""
    target = unwrap(model)
    own = target.state_dict()
    state = ckpt.raw[WEIGHTS_KEY]
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k} {tuple(state[k].shape)} vs model {tuple(v.shape)}"
              for k, v in own.items() if k in state and tuple(state[k].shape) != tuple(v.shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"missing {missing[:3]}{' ...' if len(missing) > 3 else ''}")
        if unexpected:
            parts.append(f"unexpected {unexpected[:3]}{' ...' if len(unexpected) > 3 else ''}")
        if shapes:
            parts.append(f"shape {shapes[:2]}")
        raise CheckpointError(f"{ckpt.path}: weights do not fit the model ({'; '.join(parts)})")
    target.load_state_dict(state)


def restore_rng(ckpt: Checkpoint) -> None:
    """Put the torch (and CUDA) generators back where the checkpointed run left them."""
    rng = ckpt.raw.get("rng", {})
    if "torch" in rng:
        torch.set_rng_state(rng["torch"])
    if "cuda" in rng and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])
