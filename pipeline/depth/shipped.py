"""The stereo network that ships with qseg: the default `--checkpoint` of `--depth stereonet|fused`.

Built by `make stereonet-ship` (synthetic scenes, then the 20 real KITTI odometry pairs of
../shared/realdata without labels; docs/BENCHMARKS.md ("Stereo depth") gives its provenance and its
scores on the real GT frames).  `make labels` adapts it to the user's own root (ADAPT_STEPS) first.

The package records the file's sha256 beside it (`weights/stereonet-kitti.json`, written by
`record_sha256`, which `make stereonet-ship` runs), and `default_checkpoint` checks the file against
it before anything uses it: a replaced or damaged network, or a git-lfs pointer left where the
network belongs (a clone without `git lfs pull`), is one BackendError saying what to do, never a
network used silently.  A `--checkpoint` the user names is not checked against it.
"""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.base.io_utils import atomic_write_text, sha256_file
from stereonet.errors import BackendError

__all__ = ["SHIPPED_STEREONET", "SHIPPED_RECORD", "default_checkpoint", "recorded_sha256", "record_sha256",
           "check_shipped", "LFS_POINTER_PREFIX"]

_WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
SHIPPED_STEREONET = _WEIGHTS / "stereonet-kitti.pt"
SHIPPED_RECORD = _WEIGHTS / "stereonet-kitti.json"  # {"file": ..., "sha256": ...}
LFS_POINTER_PREFIX = b"version https://git-lfs.github.com/spec/"


def recorded_sha256() -> str:
    """The sha256 the package records for the shipped network (BackendError if the record is unreadable)."""
    try:
        return str(json.loads(SHIPPED_RECORD.read_text())["sha256"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BackendError(f"{SHIPPED_RECORD}: cannot read the shipped network's recorded sha256 "
                           f"({type(exc).__name__}); reinstall qseg") from None


def record_sha256(path: str | Path | None = None) -> Path:
    """Record the sha256 of the shipped network (`path`, default SHIPPED_STEREONET) in SHIPPED_RECORD."""
    path = Path(path) if path is not None else SHIPPED_STEREONET
    record = {"file": path.name, "sha256": sha256_file(path)}
    atomic_write_text(SHIPPED_RECORD, json.dumps(record, indent=1, sort_keys=True) + "\n")
    return SHIPPED_RECORD


def check_shipped(path: Path) -> None:
    """BackendError naming `path` unless its bytes have the recorded sha256: a git-lfs pointer gets
    `git lfs pull`, any other file the way to get the shipped network back."""
    try:
        with open(path, "rb") as f:
            head = f.read(len(LFS_POINTER_PREFIX))
    except FileNotFoundError:
        raise BackendError(f"{path}: the shipped stereo network is missing; reinstall qseg, or pass --checkpoint") from None
    except OSError as exc:
        raise BackendError(f"{path}: cannot read the shipped stereo network ({exc.strerror or exc})") from None
    if head == LFS_POINTER_PREFIX:
        raise BackendError(f"{path}: is a git-lfs pointer, not the network: run `git lfs pull` in the repository "
                           "(or install qseg from a package that holds the file)")
    want, have = recorded_sha256(), sha256_file(path)
    if have != want:
        raise BackendError(f"{path}: sha256 {have[:12]} is not the one this qseg ships ({want[:12]}): the file was "
                           "replaced or damaged; restore it (git checkout, or reinstall qseg), or name your own "
                           "network with --checkpoint")


def default_checkpoint(checkpoint: str | Path | None) -> str | Path:
    """`checkpoint`, or the shipped network (checked against its recorded sha256) when none is given."""
    if checkpoint is not None:
        return checkpoint
    check_shipped(SHIPPED_STEREONET)
    return SHIPPED_STEREONET


if __name__ == "__main__":  # `python -m pipeline.depth.shipped`: record the sha256 of the network in place
    print(record_sha256())
