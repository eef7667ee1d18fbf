"""The header every qseg checkpoint starts with, shared by both trainers.

A checkpoint is a dict saved with torch.save and read with `torch.load(weights_only=True)`.  Both
the stereo network's (`pipeline.depth.checkpoint`, format "qseg-stereonet") and the quadtree
network's (`train.checkpoint`, format "qseg-train-checkpoint") start with the same keys:

    format          which program wrote it (a loader refuses any other)
    format_version  the layout version of that format (a loader refuses one it does not read)
    qseg_version    pipeline.__version__ of the writer (provenance only)
    state_dict      the network's weights
    tensor_sha256   pipeline.base.tensor_checksum over every tensor (verified on load)

and then their own entries (the config that rebuilds the model, step, optimizer, ...).
qseg-train checkpoints written before this header was shared name two of these keys differently
(`version`, `model`); `upgrade_keys` renames them on load, after their checksum was verified over
the keys as stored, so those checkpoints still load.
"""

from __future__ import annotations

import os
from typing import Any

from pipeline import __version__

__all__ = ["HEADER_KEYS", "WEIGHTS_KEY", "LEGACY_KEYS", "checkpoint_header", "read_header", "upgrade_keys"]

HEADER_KEYS = ("format", "format_version", "qseg_version")
WEIGHTS_KEY = "state_dict"
LEGACY_KEYS = {"version": "format_version", "model": WEIGHTS_KEY}  # old qseg-train name -> shared name


def checkpoint_header(fmt: str, version: int) -> dict[str, Any]:
    """The header entries of a new checkpoint of format `fmt`, layout `version`."""
    return {"format": fmt, "format_version": version, "qseg_version": __version__}


def read_header(payload: Any, path: str | os.PathLike, fmt: str, version: int, what: str,
                error: type[Exception]) -> None:
    """Check that `payload` (what torch.load returned) is a `fmt` checkpoint of layout `version`;
    raise `error` with one line naming `path` otherwise.  `what` names the kind in the message
    ("qseg-train", "qseg-stereonet")."""
    found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
    if found != fmt:
        raise error(f"{path}: not a {what} checkpoint (format: {found!r}, expected {fmt!r})")
    have = payload.get("format_version", payload.get("version"))
    if have != version:
        raise error(f"{path}: checkpoint format_version {have!r}, this code reads {version}")


def upgrade_keys(payload: dict[str, Any]) -> dict[str, Any]:
    """The payload with the shared key names (a checkpoint from before the shared header renamed)."""
    out = dict(payload)
    for old, new in LEGACY_KEYS.items():
        if old in out and new not in out:
            out[new] = out.pop(old)
    return out
