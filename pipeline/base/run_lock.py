"""One labelling run per output directory: an advisory lock file `OUT/.lock` held for the whole run.

Two runs into the same --out would delete each other's temporary files; the second one is refused
instead, naming the holder (pid, host, start time).  The lock is `fcntl.flock` on an open file, so
it goes away with the process however it ends (kill -9 included) and a stale file never blocks.
Forked children inherit the open file (and so the lock): a run's worker processes die with it
(`pipeline.labelling.pool`), and a lock whose recorded pid is dead on this host is waited for a
few seconds (the time its children take to go) before the rerun is refused.
The file itself is removed at the end of the run, and re-checked after locking: a run that locked a
file another run had just removed tries again, so two runs never hold two different files.

The machines of a split run (--num-shards M) write into one directory on purpose; each takes its
own `.lock-I-of-M`, so two processes of the same share are still refused.
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import socket
import time
from pathlib import Path
from typing import Iterator

from pipeline.base.errors import PipelineError

__all__ = ["RunLocked", "lock_name", "hold_run_lock"]

DEAD_HOLDER_WAIT_S = 5.0  # how long a lock recorded by a dead pid is waited for (its children ending)


class RunLocked(PipelineError, RuntimeError):
    """Another process holds the directory's run lock (the message names it)."""


def lock_name(shard_index: int = 0, num_shards: int = 1) -> str:
    return ".lock" if num_shards == 1 else f".lock-{shard_index}-of-{num_shards}"


def _holder_info(path: Path) -> dict:
    try:
        info = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        info = {}
    return info if isinstance(info, dict) else {}


def _holder(info: dict) -> str:
    if not info:
        return "another process (holder unknown)"
    return f"pid {info.get('pid')} on {info.get('host')} since {info.get('started')}"


def _dead_here(info: dict) -> bool:
    """The recorded holder is a process of this host that no longer exists."""
    pid = info.get("pid")
    if info.get("host") != socket.gethostname() or not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def _try_lock(fd: int, path: Path) -> dict | None:
    """flock `fd` (None on success); when another process holds it, the holder's record.  A holder
    recorded as dead on this host is waited for up to DEAD_HOLDER_WAIT_S: its children still end."""
    deadline = time.monotonic() + DEAD_HOLDER_WAIT_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return None
        except BlockingIOError:
            info = _holder_info(path)
            if not _dead_here(info) or time.monotonic() > deadline:
                return info
            time.sleep(0.05)


@contextlib.contextmanager
def hold_run_lock(directory: str | os.PathLike, name: str = ".lock", what: str = "labelling run") -> Iterator[Path]:
    """Hold DIR/name for the block; RunLocked at once if another process holds it (`what`: the
    kind of run, for the message)."""
    path = Path(directory) / name
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        info = _try_lock(fd, path)
        if info is not None:
            os.close(fd)
            dead = " (that process is gone, but processes it started still hold the lock)" if _dead_here(info) else ""
            raise RunLocked(f"{directory}: another {what} is writing here ({_holder(info)}){dead}; "
                            f"wait for it to end or use another --out (lock file {path})")
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed this file after we opened it: lock the new one
    try:
        started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"pid": os.getpid(), "host": socket.gethostname(), "started": started}).encode())
        yield path
    finally:
        # Removed while still locked: a run waiting on this file then sees it gone and retries.
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        os.close(fd)
