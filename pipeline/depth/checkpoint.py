"""StereoNet checkpoints: one file holding the weights and the config that rebuilds the model (the
header shared with qseg-train's checkpoints: pipeline.base.checkpoint_header).

Loaded with `torch.load(weights_only=True)`, so a checkpoint can hold only tensors and plain
Python containers/scalars, never arbitrary pickled objects.  Every tensor of the payload is covered
by a sha256 stored under `tensor_sha256` (pipeline.base.tensor_checksum) and checked on read, so a
damaged file is refused instead of predicting garbage; checkpoints written before that entry
existed are read unverified, with a warning on stderr.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch

from pipeline.base.checkpoint_header import WEIGHTS_KEY, checkpoint_header, read_header, upgrade_keys
from pipeline.base.errors import StereoCheckpointError
from pipeline.base.io_utils import atomic_path, first_sentence
from pipeline.base.tensor_checksum import CHECKSUM_KEY, check_checkpoint_tensors, check_finite_weights, tensor_checksum
from stereonet.config import StereoNetConfig
from stereonet.errors import StereoConfigError
from stereonet.model import StereoNet, build_model

__all__ = ["FORMAT", "FORMAT_VERSION", "save_checkpoint", "read_checkpoint", "load_model", "load_init",
           "export_checkpoint", "EXPORT_DROPS"]

# What `export_checkpoint` leaves out: the optimizer (only a resumed run needs it) and wall-clock times.
EXPORT_DROPS = ("optimizer", "elapsed_s")

FORMAT = "qseg-stereonet"
FORMAT_VERSION = 1


def save_checkpoint(path: str | os.PathLike, model: StereoNet, **extra: Any) -> None:
    """Write `model` (weights + config) and `extra` entries (step, optimizer, train config, ...)
    to `path` atomically: a killed run leaves the previous checkpoint intact."""
    payload = {
        **checkpoint_header(FORMAT, FORMAT_VERSION),
        "model_config": model.cfg.to_dict(),
        WEIGHTS_KEY: {k: v.detach().cpu() for k, v in model.state_dict().items()},
        **extra,
    }
    _write(path, payload)


def _write(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    """torch.save of `payload` (checksummed) to `path` atomically; a failed write (a full disk: torch
    says "unexpected pos") is one StereoCheckpointError and the previous file stays as it was."""
    payload[CHECKSUM_KEY] = tensor_checksum(payload)
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            torch.save(payload, f)  # a file object: the archive's inner name is fixed, not the temp name
    except (OSError, RuntimeError) as exc:
        cause = _write_cause(exc)
        raise StereoCheckpointError(f"{path}: could not write the checkpoint ({cause}); "
                                    f"the previous file, if any, is kept") from None


def _write_cause(exc: BaseException) -> str:
    """A failed torch.save's cause in a few words: an OSError's own text, else a plain reading of
    torch's "[enforce fail at inline_container.cc:...] unexpected pos" / "file write failed"."""
    if isinstance(exc, OSError) and exc.strerror:
        return exc.strerror
    text = " ".join(str(exc).split())
    if "unexpected pos" in text or "write failed" in text:
        return "write failed: disk full, a file-size limit or a file system error"
    return text[:200]


def export_checkpoint(src: str | os.PathLike, dest: str | os.PathLike) -> None:
    """Copy checkpoint `src` to `dest` without EXPORT_DROPS (a checkpoint to ship, not to resume)."""
    payload = read_checkpoint(src)
    load_model(src)  # the weights must rebuild the stored architecture
    kept = {k: v for k, v in payload.items() if k not in EXPORT_DROPS and k != CHECKSUM_KEY}
    kept["exported_from"] = {"step": payload.get("step"), "budget": payload.get("budget")}
    _write(dest, kept)


def read_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The checkpoint's dict, after checking it is a readable qseg stereonet checkpoint.

    Raises StereoCheckpointError (missing, truncated/corrupt, or not a stereonet checkpoint).
    """
    path = Path(path)
    if not path.is_file():
        raise StereoCheckpointError(f"{path}: no such checkpoint file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for damaged files; all mean the same here
        raise StereoCheckpointError(f"{path}: not a readable checkpoint (truncated or corrupt?): {first_sentence(exc)}") from None
    read_header(payload, path, FORMAT, FORMAT_VERSION, FORMAT, StereoCheckpointError)
    check_checkpoint_tensors(payload, path, StereoCheckpointError)
    return upgrade_keys(payload)


def load_model(path: str | os.PathLike, device: str | torch.device = "cpu") -> tuple[StereoNet, dict[str, Any]]:
    """Rebuild the model from the checkpoint alone -> (model in eval mode on device, checkpoint dict).

    A state dict that does not fit the stored config (another architecture, edited file), or one
    holding a NaN or inf weight, is an error; the model is never left partly random.
    """
    payload = read_checkpoint(path)
    check_finite_weights(payload.get(WEIGHTS_KEY, {}), path, StereoCheckpointError)
    try:
        cfg = StereoNetConfig.from_dict(payload["model_config"])
    except (KeyError, TypeError, StereoConfigError) as exc:
        raise StereoCheckpointError(f"{path}: bad model_config: {exc}") from exc
    model = build_model(cfg)
    try:
        model.load_state_dict(payload[WEIGHTS_KEY], strict=True)
    except (KeyError, RuntimeError) as exc:
        first = str(exc).strip().splitlines()[:3]
        raise StereoCheckpointError(f"{path}: weights do not match the stored architecture: {' '.join(first)}") from exc
    return model.to(device).eval(), payload


def load_init(path: str | os.PathLike, model_cfg: StereoNetConfig) -> StereoNet:
    """The model of checkpoint `path` (train mode, CPU) to start a run from (`--init`).

    Its max_disparity and downsample must equal `model_cfg`'s: they fix what the disparity values
    and the cost volume mean, so a mismatch would silently train another model.  The other
    architecture fields come from the checkpoint.  Raises StereoCheckpointError naming the file.
    """
    model, _payload = load_model(path)
    for field in ("max_disparity", "downsample"):
        have, want = getattr(model.cfg, field), getattr(model_cfg, field)
        if have != want:
            raise StereoCheckpointError(f"{path}: checkpoint has {field}={have}, this run asks for {want}")
    return model.train()
