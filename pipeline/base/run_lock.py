"""One run per output directory: an advisory lock file `OUT/.lock` held for the whole run.

Two runs into the same --out would delete each other's temporary files; the second one is refused
instead, naming the holder (its kind of run, pid, host, start time).  The lock is `fcntl.flock` on
an open file, so it goes away with the process however it ends (kill -9 included) and a stale file
never blocks.  Forked children inherit the open file (and so the lock): a run's worker processes
die with it (`pipeline.labelling.pool`), and a lock whose recorded pid is dead on this host is
waited for a few seconds (the time its children take to go) before the rerun is refused.
The file itself is removed at the end of the run, and re-checked after locking: a run that locked a
file another run had just removed tries again, so two runs never hold two different files.

The machines of a split run (--num-shards M) write into one directory on purpose
(`hold_share_locks`): each holds `OUT/.lock` *shared* (so shares run side by side, and a whole run,
which holds it exclusively, excludes them all and is excluded by any) and its own `.lock-I-of-M`
exclusively (so two processes of the same share are still refused).  A share with --overwrite
deletes files other shares may be writing, so it holds `OUT/.lock` exclusively too.  A shared
holder leaves the file to whichever holder ends last (the one that can turn its lock exclusive).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import json
import os
import re
import socket
import time
from pathlib import Path
from typing import Iterator

from pipeline.base.errors import PipelineError

__all__ = ["RunLocked", "RunLockError", "lock_name", "hold_run_lock", "hold_share_locks", "FOLDER_LOCK"]

DEAD_HOLDER_WAIT_S = 5.0  # how long a lock recorded by a dead pid is waited for (its children ending)
FOLDER_LOCK = ".lock"
_SHARE_LOCK = re.compile(r"^\.lock-(\d+)-of-(\d+)$")


class RunLocked(PipelineError, RuntimeError):
    """Another process holds the directory's run lock (the message names it)."""


class RunLockError(PipelineError, OSError):
    """The lock file cannot be made or written (a full disk, a read-only folder); the message names it."""


def lock_name(shard_index: int = 0, num_shards: int = 1) -> str:
    return FOLDER_LOCK if num_shards == 1 else f".lock-{shard_index}-of-{num_shards}"


def _holder_info(path: Path) -> dict:
    try:
        info = json.loads(path.read_text() or "{}")
    except (OSError, ValueError):
        info = {}
    return info if isinstance(info, dict) else {}


def _holder(info: dict) -> str:
    if not info:
        return "holder unknown"
    share = f"share {info['share']}: " if info.get("share") else ""
    return f"{share}pid {info.get('pid')} on {info.get('host')} since {info.get('started')}"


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


def _locked_inodes() -> set[int] | None:
    """Inodes with an flock lock on this host (/proc/locks), or None where that cannot be read."""
    try:
        text = Path("/proc/locks").read_text()
    except OSError:
        return None
    found = set()
    for line in text.splitlines():
        fields = line.split()
        if len(fields) > 5 and fields[1] == "FLOCK" and fields[5].count(":") == 2:
            found.add(int(fields[5].rsplit(":", 1)[1]))
    return found


def _share_holders(directory: Path) -> list[dict]:
    """The records of the shares running in `directory`: its `.lock-I-of-M` files that are locked
    (by /proc/locks; where it cannot be read, those whose recorded process is not known dead)."""
    held = _locked_inodes()
    found = []
    for path in sorted(directory.glob(".lock-*-of-*")):
        if not _SHARE_LOCK.match(path.name):
            continue
        try:
            inode = path.stat().st_ino
        except OSError:
            continue
        info = _holder_info(path)
        if (inode in held) if held is not None else not _dead_here(info):
            found.append(info)
    return found


def _refusal(directory: Path, path: Path, info: dict, what: str, shares: list[dict]) -> RunLocked:
    """The one-line refusal: the holder's kind and record (or the running shares'), and what to do."""
    if shares:
        kind = shares[0].get("what") or what
        listed = "; ".join(_holder(s) for s in shares[:4]) + (f"; and {len(shares) - 4} more" if len(shares) > 4 else "")
        return RunLocked(f"{directory}: a split {kind} is writing here ({listed}); a whole run or --overwrite needs "
                         f"the folder to itself: wait for the shares to end or use another --out")
    dead = " (that process is gone, but processes it started still hold the lock)" if _dead_here(info) else ""
    kind = info.get("what") or what
    return RunLocked(f"{directory}: another {kind} is writing here ({_holder(info)}){dead}; "
                     f"wait for it to end or use another --out (lock file {path})")


def _try_lock(fd: int, path: Path, shared: bool) -> dict | None:
    """flock `fd` (None on success); when another process holds it, the holder's record.  A holder
    recorded as dead on this host is waited for up to DEAD_HOLDER_WAIT_S: its children still end."""
    deadline = time.monotonic() + DEAD_HOLDER_WAIT_S
    while True:
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
            return None
        except BlockingIOError:
            info = _holder_info(path)
            if not _dead_here(info) or time.monotonic() > deadline:
                return info
            time.sleep(0.05)


def _open(path: Path) -> int:
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as err:
        raise RunLockError(f"{path}: cannot make the run lock ({err.strerror or err})") from None


def _record(fd: int, path: Path, what: str, share: str | None) -> None:
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    info = {"pid": os.getpid(), "host": socket.gethostname(), "started": started, "what": what}
    if share:
        info["share"] = share
    try:
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(info).encode())
    except OSError as err:
        raise RunLockError(f"{path}: cannot write the run lock ({err.strerror or err})") from None


@contextlib.contextmanager
def hold_run_lock(directory: str | os.PathLike, name: str = FOLDER_LOCK, what: str = "labelling run",
                  shared: bool = False, share: str | None = None) -> Iterator[Path]:
    """Hold DIR/name for the block; RunLocked at once if another process holds it (`what`: the kind
    of run, recorded for the message of the one refused; `share`: "I of M", recorded too).
    shared: hold it shared (other shared holders allowed, an exclusive one refused; nothing is
    recorded in the file).  RunLockError when the lock file cannot be made or written."""
    directory = Path(directory)
    path = directory / name
    while True:
        fd = _open(path)
        info = _try_lock(fd, path, shared)
        if info is not None:
            os.close(fd)
            shares = _share_holders(directory) if name == FOLDER_LOCK and not shared else []
            raise _refusal(directory, path, info, what, shares)
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)  # the holder removed this file after we opened it: lock the new one
    try:
        if shared:  # no record: shared holders would write over each other's (theirs are in their share locks)
            with contextlib.suppress(OSError):
                os.ftruncate(fd, 0)  # nor a stale one of a killed exclusive holder
        else:
            _record(fd, path, what, share)
        yield path
    finally:
        # Removed while still locked (exclusively), so a run waiting on this file then sees it gone and
        # retries.  A shared holder removes it only if it is the last: if another still holds it, the
        # conversion fails (and drops this lock, which is released now anyway).
        last = True
        if shared:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                last = False
        if last:
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
        os.close(fd)


@contextlib.contextmanager
def hold_share_locks(directory: str | os.PathLike, shard_index: int, num_shards: int, exclusive: bool,
                     what: str = "labelling run") -> Iterator[None]:
    """The locks of share `shard_index` of `num_shards` writing into `directory`: the whole run
    (num_shards 1) holds `.lock` alone; a share holds `.lock` shared, or exclusively when
    `exclusive` (--overwrite), and its own `.lock-I-of-M`."""
    if num_shards == 1:
        with hold_run_lock(directory, FOLDER_LOCK, what):
            yield
        return
    share = f"{shard_index} of {num_shards}"
    with hold_run_lock(directory, FOLDER_LOCK, what, shared=not exclusive, share=share):
        with hold_run_lock(directory, lock_name(shard_index, num_shards), what, share=share):
            yield
