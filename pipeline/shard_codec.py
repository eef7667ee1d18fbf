"""HDF5's filter pipeline for one chunk (shuffle -> deflate -> fletcher32), in plain Python.

The shard writer stores the per-frame image, map and depth chunks with `write_direct_chunk`, so the
expensive part, deflating a 1.3 MB image, runs in the worker that labelled the frame and not in
the one process that writes the shards.  The bytes are exactly what HDF5's own filters would
decode: a byte shuffle for items wider than one byte, a zlib stream, and HDF5's Fletcher-32
checksum of the compressed bytes appended little-endian.  No h5py here (see pipeline.shards).
"""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["encode_chunk", "fletcher32"]


def _fold(total: int) -> int:
    """HDF5 folds its 16-bit sums by end-around carry: the result is total mod 65535, except
    that a non-zero multiple of 65535 comes out as 0xffff (0 stays 0)."""
    return 0 if total == 0 else 1 + (total - 1) % 65535


def fletcher32(data: bytes) -> int:
    """HDF5's Fletcher-32 (H5_checksum_fletcher32): big-endian 16-bit words, an odd last byte
    taken as the high byte of one more word; sum1 = sum of words, sum2 = sum of running sums."""
    b = np.frombuffer(data, dtype=np.uint8)
    if len(b) % 2:
        b = np.concatenate([b, np.zeros(1, np.uint8)])
    words = (b[0::2].astype(np.int64) << 8) | b[1::2]
    # sum of the running sums = sum_i (m - i) * w_i; int64 holds it for chunks up to ~2 GB / 65535.
    weights = np.arange(len(words), 0, -1, dtype=np.int64)
    sum1, sum2 = int(words.sum()), int((words * weights).sum())
    return (_fold(sum2) << 16) | _fold(sum1)


def encode_chunk(array: np.ndarray, level: int) -> bytes:
    """One chunk's stored bytes under shuffle + gzip(level) + fletcher32 (HDF5's filter order)."""
    a = np.ascontiguousarray(array)
    raw = a.view(np.uint8).reshape(-1, a.itemsize).T.tobytes() if a.itemsize > 1 else a.tobytes()
    packed = zlib.compress(raw, level)
    return packed + fletcher32(packed).to_bytes(4, "little")
