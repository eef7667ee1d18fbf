"""PNG decoding whose libpng complaints become part of the error naming the file, never a bare line.

libpng reports a damaged file (a CRC error, a bad zlib stream) by printing `libpng error: IDAT: CRC
error` on the process's stderr, naming no file, and cv2 returns None.  `decode_png` listens to fd 2
the way `pipeline.base.jpeg_decode` does (the same lock: one redirection of fd 2 at a time) and
quotes what libpng said in the FrameError; a warning on a PNG that still decodes is dropped (the
pixels are whole: libpng fails on damaged data, it does not warn).
"""

from __future__ import annotations

import os

import cv2
import numpy as np

from labels.errors import FrameError
from pipeline.base.jpeg_decode import stderr_captured  # fd 2, under the decoders' one lock

__all__ = ["decode_png", "read_png"]

_MAX_QUOTED = 200  # characters of libpng's message quoted in the error


def decode_png(data: bytes | np.ndarray, flags: int, path: object, kind: str = "PNG") -> np.ndarray:
    """cv2.imdecode of PNG bytes `data` (or BMP, PPM: cv2 goes by the content; `kind` names it) with cv2
    `flags`; FrameError naming `path` (and quoting libpng) when they do not decode."""
    buffer = np.frombuffer(data, dtype=np.uint8) if isinstance(data, (bytes, bytearray)) else data
    with stderr_captured() as said:
        image = cv2.imdecode(buffer, flags)
    if image is None:
        message = " ".join(said[0].replace("libpng error:", "").split())
        what = "cannot decode PNG" if kind == "PNG" else f"not a readable {kind}"
        raise FrameError(f"{path}: {what}" + (f" (libpng: {message[:_MAX_QUOTED]})" if message else ""))
    return image


def read_png(path: str | os.PathLike, flags: int, kind: str = "PNG") -> np.ndarray:
    """`decode_png` of the file at `path` (FrameError when it cannot be read)."""
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise FrameError(f"{path}: cannot read ({exc.strerror or exc})") from None
    return decode_png(data, flags, path, kind)
