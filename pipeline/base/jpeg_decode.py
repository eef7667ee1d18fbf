"""JPEG decoding that fails on damaged compressed data instead of returning a half-garbage image.

libjpeg treats damage inside the entropy-coded data (zeroed or overwritten bytes, markers intact) as
a warning: it prints `Corrupt JPEG data: ...` on the process's stderr, naming no file, and cv2 hands
back an image whose rows below the damage are garbage.  Only a full Huffman decode can see such
damage, so `decode_jpeg` lets cv2 decode and listens to what libjpeg says: file descriptor 2 is
pointed at an in-memory file around the call, and any text libjpeg writes there fails the decode
with a FrameError naming the file and quoting the warning.

Redirecting fd 2 is process-wide, so decodes take one lock (other threads' decodes wait), and a
fork waits for the lock (`os.register_at_fork`): a child never inherits a half-redirected stderr or
a held lock.  Python's own buffered stderr is flushed first, so text written before the decode is
not mistaken for the decoder's.
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import threading
from typing import Iterator

import cv2
import numpy as np

from labels.errors import FrameError

__all__ = ["decode_jpeg", "stderr_captured"]

_LOCK = threading.Lock()
os.register_at_fork(before=_LOCK.acquire, after_in_parent=_LOCK.release, after_in_child=_LOCK.release)
_MAX_QUOTED = 200  # characters of the decoder's message quoted in the error


def decode_jpeg(data: bytes | np.ndarray, flags: int, path: object) -> np.ndarray:
    """cv2.imdecode of JPEG bytes `data` with cv2 `flags`; FrameError naming `path` when the data
    does not decode or libjpeg warns about it (damaged entropy-coded data, a premature end)."""
    buffer = np.frombuffer(data, dtype=np.uint8) if isinstance(data, (bytes, bytearray)) else data
    with stderr_captured() as said:
        image = cv2.imdecode(buffer, flags)
    message = " ".join(said[0].split())
    if message:
        raise FrameError(f"{path}: damaged JPEG data (libjpeg: {message[:_MAX_QUOTED]})")
    if image is None:
        raise FrameError(f"{path}: cannot decode JPEG")
    return image


@contextlib.contextmanager
def stderr_captured() -> Iterator:
    """Point fd 2 at an in-memory file for the block; yields a one-item list that
    holds, after the block, the text written there."""
    said = [""]
    with _LOCK:
        with contextlib.suppress(Exception):
            sys.stderr.flush()
        sink = _memory_file()
        saved = os.dup(2)
        try:
            os.dup2(sink.fileno(), 2)
            try:
                yield said
            finally:
                os.dup2(saved, 2)
            sink.seek(0)
            said[0] = sink.read().decode("utf-8", "replace")
        finally:
            os.close(saved)
            sink.close()


def _memory_file():
    """A binary read/write file object in memory (memfd on Linux), else an anonymous temporary file."""
    if hasattr(os, "memfd_create"):
        return os.fdopen(os.memfd_create("qseg-jpeg-stderr", os.MFD_CLOEXEC), "w+b")
    return tempfile.TemporaryFile()
