"""HDF5's filter pipeline for one chunk (shuffle -> deflate -> fletcher32), in plain Python.

The shard writer stores the per-frame image, map and depth chunks with `write_direct_chunk`, so the
expensive part of storing a frame runs in the worker that labelled it and not in the one process
that writes the shards.  The bytes are exactly what HDF5's own filters would decode: a byte shuffle
for items wider than one byte, a zlib stream, and HDF5's Fletcher-32 checksum of the (compressed)
bytes appended little-endian.  A dataset without the gzip filter (the image, see pipeline.shards.store)
stores the raw bytes plus the checksum.  No h5py here (see pipeline.shards.store).
"""

from __future__ import annotations

import zlib

import numpy as np

__all__ = ["encode_chunk", "fletcher32"]

# Words per block of the blocked Fletcher-32 sum.  Within a block every partial sum is an exact
# float64 integer: sum_j j * w_j < BLOCK**2 * 2**16 = 2**40 < 2**53.
_BLOCK = 4096
_MOD = 65535


def _fold(total: int, nonzero: bool) -> int:
    """HDF5 folds its 16-bit sums by end-around carry: the result is total mod 65535, except
    that a non-zero multiple of 65535 comes out as 0xffff (a sum of all-zero words stays 0).
    `total` may already be reduced mod 65535; `nonzero` says whether the true sum is > 0."""
    if not nonzero:
        return 0
    return total % _MOD or 0xFFFF


def fletcher32(data: bytes) -> int:
    """HDF5's Fletcher-32 (H5_checksum_fletcher32): big-endian 16-bit words w_0..w_(m-1), an odd
    last byte taken as the high byte of one more word; sum1 = sum of words, sum2 = sum of the
    running sums = sum_i (m - i) * w_i, each folded as in `_fold`.

    Computed in blocks of _BLOCK words with float64 matrix products (exact, see _BLOCK), which
    is ~15x faster than one int64 pass over weights: ~1 ms for a 1.3 MB image chunk.
    """
    b = np.frombuffer(data, dtype=np.uint8)
    m = (len(b) + 1) // 2
    if m == 0:
        return 0
    k = -(-m // _BLOCK)
    padded = np.zeros(2 * k * _BLOCK, dtype=np.uint8)  # zero words add nothing to either sum
    padded[:len(b)] = b
    words = padded.view(">u2").astype(np.float64).reshape(k, _BLOCK)
    block_sum = words.sum(axis=1).astype(np.int64)                          # < 2**28 each
    block_rank = (words @ np.arange(_BLOCK, dtype=np.float64)).astype(np.int64)  # sum_j j * w_kj
    # Word j of block k has weight m - k*_BLOCK - j; reduce mod 65535 before multiplying so
    # that int64 never overflows, whatever the chunk size.
    first = (m - np.arange(k, dtype=np.int64) * _BLOCK) % _MOD
    sum1 = int(block_sum.sum())
    sum2 = int(((first * (block_sum % _MOD)) % _MOD).sum()) - int((block_rank % _MOD).sum())
    return (_fold(sum2, sum1 > 0) << 16) | _fold(sum1, sum1 > 0)


def encode_chunk(array: np.ndarray, level: int | None) -> bytes:
    """One chunk's stored bytes under shuffle + gzip(level) + fletcher32 (HDF5's filter order),
    or, with level None, under fletcher32 alone (a dataset without the gzip and shuffle filters)."""
    a = np.ascontiguousarray(array)
    if level is None:
        packed = a.tobytes()
    else:
        raw = a.view(np.uint8).reshape(-1, a.itemsize).T.tobytes() if a.itemsize > 1 else a.tobytes()
        packed = zlib.compress(raw, level)
    return packed + fletcher32(packed).to_bytes(4, "little")
