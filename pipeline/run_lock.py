"""One labelling run per output directory: an advisory lock file `OUT/.lock` held for the whole run.

Two runs into the same --out would delete each other's temporary files; the second one is refused
instead, naming the holder (pid, host, start time).  The lock is `fcntl.flock` on an open file, so
it goes away with the process however it ends (kill -9 included) and a stale file never blocks.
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
from pathlib import Path
from typing import Iterator

from pipeline.errors import PipelineError

__all__ = ["RunLocked", "lock_name", "hold_run_lock"]


class RunLocked(PipelineError, RuntimeError):
    """Another process holds the directory's run lock (the message names it)."""


def lock_name(shard_index: int = 0, num_shards: int = 1) -> str:
    return ".lock" if num_shards == 1 else f".lock-{shard_index}-of-{num_shards}"


def _holder(path: Path) -> str:
    try:
        info = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        info = {}
    if not info:
        return "another process (holder unknown)"
    return f"pid {info.get('pid')} on {info.get('host')} since {info.get('started')}"


@contextlib.contextmanager
def hold_run_lock(directory: str | os.PathLike, name: str = ".lock", kind: str = "labelling") -> Iterator[Path]:
    """Hold DIR/name for the block; RunLocked at once if another process holds it.  `kind` names
    the run in the message ("another {kind} run is writing here")."""
    path = Path(directory) / name
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RunLocked(f"{directory}: another {kind} run is writing here ({_holder(path)}); "
                            f"wait for it to end or use another --out (lock file {path})") from None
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
