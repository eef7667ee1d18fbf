"""JPEG files checked without decoding them: start marker, frame header (size), end marker.

KITTI raw as many keep it is JPEG: monodepth2's instructions convert every PNG to `.jpg` (quality 92,
same names).  `jpeg_size` lets a scan over tens of thousands of such frames refuse a file that is
not a JPEG, has no frame header or is truncated (no EOI marker at its end) without decoding it.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path
from typing import BinaryIO

from labels.errors import FrameError

__all__ = ["jpeg_size", "jpeg_frame_size", "JPEG_SUFFIXES", "JPEG_SOI"]

JPEG_SUFFIXES = (".jpg", ".jpeg")
JPEG_SOI, _EOI = b"\xff\xd8", b"\xff\xd9"
# Start-of-frame markers (baseline, extended, progressive, lossless; Huffman or arithmetic): they hold
# the image size.  C4 (DHT), C8 (JPG) and CC (DAC) share the range but are not frame headers.
_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}
# Markers with no length field after them (RST0-7, SOI, EOI, TEM).
_STANDALONE = frozenset(range(0xD0, 0xDA)) | {0x01}
# Encoders may pad after EOI; this many trailing bytes are searched for it.
_TAIL = 64


def jpeg_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) from the JPEG frame header; FrameError naming the file if it is missing,
    not a JPEG, has no frame header, or is truncated (no EOI marker at the end)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            if f.read(2) != JPEG_SOI:
                raise FrameError(f"{path}: not a JPEG file")
            size = jpeg_frame_size(f, path)
            if size[0] == 0 or size[1] == 0:
                raise FrameError(f"{path}: JPEG frame header gives size {size[0]}x{size[1]}")
            f.seek(0, os.SEEK_END)
            end = f.tell()
            f.seek(max(0, end - _TAIL))
            tail = f.read()
    except FileNotFoundError:
        raise FrameError(f"{path}: file not found") from None
    except OSError as exc:
        raise FrameError(f"{path}: cannot read ({exc.strerror})") from None
    if not tail.rstrip(b"\x00").endswith(_EOI):
        raise FrameError(f"{path}: truncated JPEG (no EOI marker at the end)")
    return size


def jpeg_frame_size(f: BinaryIO, path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of the first frame header, walking the marker segments of binary file `f`
    from just after SOI (pipeline.base.image_header runs it over the first bytes of a file); FrameError
    naming `path` when the segments end, or the image data starts, before a frame header."""
    while True:
        byte = f.read(1)
        if byte != b"\xff":
            raise FrameError(f"{path}: corrupt JPEG (no frame header before the image data)")
        marker = f.read(1)
        while marker == b"\xff":  # fill bytes before a marker
            marker = f.read(1)
        if not marker:
            raise FrameError(f"{path}: truncated JPEG (ends before its frame header)")
        code = marker[0]
        if code in _STANDALONE:
            if code == 0xD9:
                raise FrameError(f"{path}: corrupt JPEG (no frame header before the image data)")
            continue
        head = f.read(2)
        if len(head) < 2:
            raise FrameError(f"{path}: truncated JPEG (ends before its frame header)")
        (length,) = struct.unpack(">H", head)
        if code in _SOF:
            body = f.read(5)
            if len(body) < 5:
                raise FrameError(f"{path}: truncated JPEG (ends inside its frame header)")
            height, width = struct.unpack(">HH", body[1:5])
            return int(width), int(height)
        if length < 2:
            raise FrameError(f"{path}: corrupt JPEG (segment length {length})")
        f.seek(length - 2, os.SEEK_CUR)
