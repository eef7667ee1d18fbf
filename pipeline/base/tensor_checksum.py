"""Checksums and finiteness checks over the tensors of a checkpoint payload (both checkpoint kinds).

torch's zip format does not verify its records when loading, so a flipped bit inside a weight
loads silently.  Each checkpoint therefore stores `tensor_checksum(payload)` under CHECKSUM_KEY
and the loader recomputes it:

    payload[CHECKSUM_KEY] = tensor_checksum(payload)         # before torch.save
    verify_tensor_checksum(torch.load(...), path)            # after torch.load; raises on mismatch

The checksum is sha256 over every tensor found in the payload's dicts/lists/tuples, visited in
sorted key order, each as its key path, dtype, shape and raw bytes, so a change of any value,
shape or dtype changes it.  Non-tensor values are not covered (the config has its own hash).
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Iterator
from typing import Any

import torch

from pipeline.base.errors import PipelineError

__all__ = ["CHECKSUM_KEY", "ChecksumError", "iter_tensors", "tensor_checksum", "verify_tensor_checksum",
           "check_checkpoint_tensors", "non_finite_tensors", "check_finite_weights"]

CHECKSUM_KEY = "tensor_sha256"


class ChecksumError(PipelineError, ValueError):
    """The tensors of a checkpoint do not match the checksum stored with them (the file changed)."""


def iter_tensors(obj: Any, prefix: str = "") -> Iterator[tuple[str, torch.Tensor]]:
    """(key path, tensor) for every tensor inside nested dicts/lists/tuples, in a stable order.

    Dict keys are visited sorted by their text (optimizer state keys are ints, module keys str),
    so the order does not depend on how the dict was built.
    """
    if isinstance(obj, torch.Tensor):
        yield prefix, obj
    elif isinstance(obj, dict):
        for key in sorted(obj, key=str):
            if not (prefix == "" and key == CHECKSUM_KEY):
                yield from iter_tensors(obj[key], f"{prefix}/{key}")
    elif isinstance(obj, (list, tuple)):
        for i, item in enumerate(obj):
            yield from iter_tensors(item, f"{prefix}/{i}")


def tensor_checksum(payload: Any) -> str:
    """sha256 hex digest over the tensors of `payload` (its CHECKSUM_KEY entry excluded)."""
    digest = hashlib.sha256()
    for name, tensor in iter_tensors(payload):
        t = tensor.detach().cpu().contiguous()
        digest.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        digest.update(t.reshape(-1).view(torch.uint8).numpy().tobytes())
    return digest.hexdigest()


def verify_tensor_checksum(payload: dict, path: object) -> bool:
    """Raise ChecksumError naming `path` if the stored checksum does not match the tensors.

    Returns False for a payload without a checksum (written before checksums existed: the caller
    decides), True when it was verified.
    """
    stored = payload.get(CHECKSUM_KEY)
    if stored is None:
        return False
    if tensor_checksum(payload) != stored:
        raise ChecksumError(f"{path}: checkpoint tensors do not match their stored checksum "
                            "(the file was changed or damaged after it was written)")
    return True


def check_checkpoint_tensors(payload: dict, path: object, error: type[Exception]) -> None:
    """What both checkpoint loaders do: raise `error` (one line naming `path`) on a mismatch; a
    checkpoint from before checksums existed is accepted, so that trained models stay usable, with
    a one-line warning on stderr that it was not verified."""
    try:
        verified = verify_tensor_checksum(payload, path)
    except ChecksumError as exc:
        raise error(str(exc)) from None
    if not verified:
        print(f"warning: {path}: no {CHECKSUM_KEY} (written by an older qseg): tensors not verified",
              file=sys.stderr)


def non_finite_tensors(obj: Any, limit: int = 3) -> list[str]:
    """Key paths of up to `limit` floating-point tensors in `obj` holding nan or inf."""
    bad = []
    for name, tensor in iter_tensors(obj):
        if tensor.is_floating_point() or tensor.is_complex():
            if not bool(torch.isfinite(tensor).all()):
                bad.append(name)
                if len(bad) >= limit:
                    break
    return bad


def check_finite_weights(weights: Any, path: object, error: type[Exception]) -> None:
    """Raise `error` (one line naming `path` and up to three tensors) when the state dict `weights`
    holds a NaN or inf: what both checkpoint loaders do after the checksum, which proves the bytes
    are as written, not that the weights were ever usable."""
    bad = non_finite_tensors(weights)
    if bad:
        raise error(f"{path}: non-finite weights (NaN or inf) in {', '.join(b.lstrip('/') for b in bad)}; "
                    "this network cannot predict (use an earlier checkpoint)")
