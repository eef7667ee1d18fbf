"""A text note inside PNG bytes (a `tEXt` chunk), which cv2 can neither write nor read.

PNG files are a signature and then chunks (length, type, data, CRC-32); `tEXt` holds
`keyword NUL text` in Latin-1 and every decoder skips it.  qseg uses one to store a checksum with
an image file (the proxy cache: `pipeline.depth.proxy_cache`) so that the file checks itself and
stock tools still read it.
"""

from __future__ import annotations

import struct
import zlib

__all__ = ["add_text", "read_text"]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def add_text(png: bytes, keyword: str, text: str) -> bytes:
    """`png` with a tEXt chunk `keyword`=`text` inserted right before its IEND chunk."""
    end = png.rfind(b"IEND")
    if not png.startswith(_SIGNATURE) or end < 12:
        raise ValueError("not PNG bytes (no signature or IEND chunk)")
    return png[:end - 4] + _chunk(b"tEXt", keyword.encode("latin-1") + b"\0" + text.encode("latin-1")) + png[end - 4:]


def read_text(png: bytes, keyword: str) -> str | None:
    """The text of the first tEXt chunk named `keyword` (its CRC checked), else None (also for
    bytes that are not a PNG or whose chunks run past the end)."""
    if not png.startswith(_SIGNATURE):
        return None
    at, want = len(_SIGNATURE), keyword.encode("latin-1") + b"\0"
    while at + 12 <= len(png):
        (length,) = struct.unpack(">I", png[at:at + 4])
        kind, data = png[at + 4:at + 8], png[at + 8:at + 8 + length]
        if len(data) < length or at + 12 + length > len(png):
            return None
        if kind == b"tEXt" and data.startswith(want):
            (crc,) = struct.unpack(">I", png[at + 8 + length:at + 12 + length])
            return data[len(want):].decode("latin-1") if crc == zlib.crc32(kind + data) else None
        if kind == b"IEND":
            return None
        at += 12 + length
    return None
