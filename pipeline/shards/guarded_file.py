"""The file a shard is written through: a write error (a full disk, a file-size limit) is recorded,
never shown to HDF5.

HDF5 does not survive a failed write: its metadata cache is left inconsistent, a later write or the
flush on close fails again (h5py prints those from object finalisers), and writing on (the shard's
attributes) can crash the interpreter.  So the shard goes through h5py's file-object driver onto a
`GuardedFile`: the first OSError of a write, truncate or flush is kept in `error`, and from then on
writes land in memory (reads see them), so HDF5 always sees success and closes cleanly.  The writer
checks `error` after each frame and at the end, and drops the file (`pipeline.shards.store`).  What
lands in memory is at most the rest of one frame plus the shard's metadata: the writer stops at the
next check.
"""

from __future__ import annotations

import io
import os

__all__ = ["GuardedFile"]


class GuardedFile(io.RawIOBase):
    """A binary read/write file at `path` (created or truncated) whose write errors are kept in `error`."""

    def __init__(self, path: str | os.PathLike) -> None:
        super().__init__()
        self._file = open(path, "w+b", buffering=0)
        self.error: OSError | None = None
        self._pos = 0
        self._size = 0
        self._spilled: list[tuple[int, bytes]] = []  # (offset, bytes) written after the error, in order

    def readable(self) -> bool:
        return True

    def writable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self._pos, os.SEEK_END: self._size}[whence]
        self._pos = base + offset
        return self._pos

    def tell(self) -> int:
        return self._pos

    def write(self, data) -> int:
        view = memoryview(data).cast("B")
        if self.error is None:
            try:
                self._file.seek(self._pos)
                done = 0
                while done < len(view):
                    done += self._file.write(view[done:])
            except OSError as err:
                self.error = err
        if self.error is not None:
            self._spilled.append((self._pos, view.tobytes()))
        self._pos += len(view)
        self._size = max(self._size, self._pos)
        return len(view)

    def readinto(self, buffer) -> int:
        view = memoryview(buffer).cast("B")
        n = max(0, min(len(view), self._size - self._pos))
        self._file.seek(self._pos)
        got = self._file.readinto(view[:n]) or 0
        view[got:n] = bytes(n - got)  # never written to disk (spilled, or a hole)
        for at, data in self._spilled:  # later writes last: they win
            lo, hi = max(at, self._pos), min(at + len(data), self._pos + n)
            if lo < hi:
                view[lo - self._pos:hi - self._pos] = data[lo - at:hi - at]
        self._pos += n
        return n

    def truncate(self, size: int | None = None) -> int:
        size = self._pos if size is None else size
        if self.error is None:
            try:
                self._file.truncate(size)
            except OSError as err:
                self.error = err
        self._size = size
        return size

    def flush(self) -> None:
        if self.error is None and not self._file.closed:
            try:
                self._file.flush()
            except OSError as err:
                self.error = err

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
        self._spilled.clear()
        super().close()
