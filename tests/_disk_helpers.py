"""Helpers of the disk-fault tests: a really full disk (a small tmpfs) and a really read-only folder
(a read-only bind mount; for a non-root user a folder without write permission does).  A test that
needs a mount is skipped where the user may not mount; the file-size-limit tests (`ulimit -f`, in
`limited_file_size`) run everywhere."""

from __future__ import annotations

import contextlib
import errno
import os
import resource
import signal
import subprocess
from pathlib import Path
from typing import Callable, Iterator

import pytest


def _mount(*args: str) -> bool:
    return subprocess.run(["mount", *args], capture_output=True).returncode == 0


def _umount(path: Path) -> None:
    subprocess.run(["umount", "-l", str(path)], capture_output=True)


@contextlib.contextmanager
def full_disk(path: Path, size: str = "256k") -> Iterator[Path]:
    """`path` as the mount point of a tmpfs of `size` that is filled to the last byte (skip if the
    user cannot mount)."""
    path.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or not _mount("-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)):
        pytest.skip("needs root to mount a small tmpfs (a full disk)")
    try:
        fill(path)
        yield path
    finally:
        _umount(path)


def fill(path: Path) -> None:
    """Write into `path`/.fill until the file system is full."""
    with open(path / ".fill", "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 4096)
        except OSError as err:
            assert err.errno == errno.ENOSPC, err


@contextlib.contextmanager
def read_only(path: Path) -> Iterator[Path]:
    """`path` (an existing folder) read-only for the block: a read-only bind mount for root (whom
    permissions do not stop), no write permission for anyone else."""
    if os.geteuid() != 0:
        mode = path.stat().st_mode
        path.chmod(0o555)
        try:
            yield path
        finally:
            path.chmod(mode)
        return
    if not (_mount("--bind", str(path), str(path)) and _mount("-o", "remount,ro,bind", str(path))):
        _umount(path)
        pytest.skip("cannot make a read-only bind mount")
    try:
        yield path
    finally:
        _umount(path)


def limited_file_size(max_bytes: int) -> Callable[[], None]:
    """A `preexec_fn` for subprocess: what `ulimit -f` does (SIGXFSZ as the shell leaves it, default)."""

    def limit() -> None:
        signal.signal(signal.SIGXFSZ, signal.SIG_DFL)
        resource.setrlimit(resource.RLIMIT_FSIZE, (max_bytes, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    return limit
