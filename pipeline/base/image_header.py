"""An image file's size from its header, checked against the pixel budget before anything decodes it.

A 1 MB PNG of zeros can claim 20000x20000 pixels (1.2 GB once decoded), and a header claiming
100000x100000 makes cv2 fail with a traceback; neither may take a run down.  `header_size` reads
the size of PNG (IHDR), JPEG (the SOFn segment), BMP and binary PPM/PGM headers from the first
bytes of the file; `check_image_file` refuses a file whose size is missing from its header or over
the budget (`labels.geometry.MAX_IMAGE_PIXELS`) with a FrameError naming it, so every reader
(labelling frames, `qseg-train predict`) skips or fails that one image.
"""

from __future__ import annotations

import io
import os
import struct
from pathlib import Path

from labels.errors import FrameError
from labels.geometry import image_size_problem
from pipeline.base.jpeg_header import JPEG_SOI, jpeg_frame_size

__all__ = ["header_size", "check_image_file", "HEADER_BYTES"]

HEADER_BYTES = 1 << 18  # JPEG metadata (EXIF, ICC) before the SOF segment rarely exceeds this
_PNG = b"\x89PNG\r\n\x1a\n"


def header_size(head: bytes) -> tuple[int, int] | None:
    """(width, height) from the first bytes of a PNG, JPEG, BMP or binary PPM/PGM file; None when
    the bytes are none of these or the size is not among them."""
    if head[:8] == _PNG:
        if len(head) >= 24 and head[12:16] == b"IHDR":
            return struct.unpack(">II", head[16:24])
        return None
    if head[:2] == JPEG_SOI:
        return _jpeg_size(head)
    if head[:2] == b"BM" and len(head) >= 26:
        width, height = struct.unpack("<ii", head[18:26])
        return width, abs(height)  # a negative height: rows stored top-down
    if head[:2] in (b"P5", b"P6"):
        fields = head[2:64].split(b"#")[0].split()  # magic, then width and height (no comments)
        if len(fields) >= 2 and fields[0].isdigit() and fields[1].isdigit():
            return int(fields[0]), int(fields[1])
    return None


def _jpeg_size(head: bytes) -> tuple[int, int] | None:
    """The frame size pipeline.base.jpeg_header reads, from a JPEG's first bytes; None where it finds none."""
    try:
        return jpeg_frame_size(io.BytesIO(head[2:]), "<header>")
    except FrameError:
        return None


def check_image_file(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of an image file, from its header; FrameError naming the file when it cannot
    be read, its header gives no size, or the size is over the pixel budget."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(HEADER_BYTES)
    except FileNotFoundError:
        raise FrameError(f"{path}: file not found") from None
    except OSError as exc:
        raise FrameError(f"{path}: cannot read ({exc.strerror or exc})") from None
    size = header_size(head)
    if size is None:
        raise FrameError(f"{path}: not a readable image (no size in its header: not a PNG, JPEG, BMP or PPM "
                         "file, or a damaged one)")
    problem = image_size_problem(*size)
    if problem:
        raise FrameError(f"{path}: its header says {problem}; not decoded")
    return size
