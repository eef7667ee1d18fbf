"""SGBM proxy targets of a training frame, computed when the frame is first sampled and kept on disk.

Streaming stereo training (`pipeline.depth.training_data`) asks for the proxies of each frame it samples;
computing them (SGBM on both views, about 0.7 s a frame at 1242x375) is the costly part, so they are
written once per frame into a cache folder that a rerun, a resumed run or another run on the same
frames reuses.  A cache entry is keyed by the frame's pixels and the SGBM config, never by a path:
a moved root still hits, a changed image or config misses.

Entry format: one 16-bit grey PNG `<key[:2]>/<key>.png` of height 2H, the left view's proxy above the
right view's, in 1/16 px (SGBM's own fixed point, so storing is lossless; 0 = untrusted).  Proxies
are always passed through that encoding, cache or not, so a run gives the same weights with a cold
cache, a warm one or none.  Writes are atomic (temp name + rename): workers racing on one frame
write the same bytes, and a killed run leaves no half entry.  A cache that cannot be written (full,
read-only, an entry that is a folder) is one ProxyCacheError naming it (`pipeline.depth.proxy_cache_errors`).

Each entry checks itself: a tEXt chunk `qseg-sha256` (pipeline.base.png_text) holds the sha256 of
the entry's key and its pixels, so an entry whose pixels are not those written under its key (a
swapped, zeroed or damaged file, or one written before the checksum existed) is recomputed and
rewritten, with a one-line warning, never used as a training target.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from labels.errors import FrameError
from pipeline.base.io_utils import atomic_path, canonical_json
from pipeline.base.png_text import add_text, read_text
from pipeline.base.png_decode import decode_png
from pipeline.depth.proxy_cache_errors import cache_write_error
from stereonet.proxy import proxy_disparities
from stereonet.sgbm import SgbmConfig

__all__ = ["ProxyCache", "SUBPIXEL", "encode_proxies", "decode_proxies"]

SUBPIXEL = 16  # SGBM's fixed point: disparities are multiples of 1/16 px
CHECKSUM_TEXT = "qseg-sha256"  # the tEXt keyword of an entry's checksum


def entry_checksum(key: str, encoded: np.ndarray) -> str:
    """sha256 hex of an entry's key and its (2H, W) uint16 pixels: binds the pixels to the key."""
    h = hashlib.sha256(key.encode())
    h.update(repr(encoded.shape).encode())
    h.update(np.ascontiguousarray(encoded, dtype="<u2").data)
    return h.hexdigest()


def encode_proxies(proxies: np.ndarray) -> np.ndarray:
    """(2, H, W) float32 px -> (2H, W) uint16 in 1/16 px."""
    scaled = np.round(np.clip(proxies, 0, 65535 / SUBPIXEL) * SUBPIXEL)
    return scaled.astype(np.uint16).reshape(-1, proxies.shape[-1])


def decode_proxies(image: np.ndarray) -> np.ndarray:
    """(2H, W) uint16 -> (2, H, W) float32 px."""
    return (image.astype(np.float32) / SUBPIXEL).reshape(2, -1, image.shape[-1])


class ProxyCache:
    """Trusted SGBM disparities of both views of a frame, `(2, H, W)` float32 px (stereonet.proxy).

    directory: the cache folder (created on first write), or None to compute every time.
    """

    def __init__(self, directory: str | os.PathLike | None, cfg: SgbmConfig) -> None:
        self.directory = Path(directory) if directory is not None else None
        self.cfg = cfg
        self._config_key = canonical_json(cfg.to_dict()).encode()

    def key(self, left: np.ndarray, right: np.ndarray) -> str:
        h = hashlib.sha256(self._config_key)
        h.update(repr(left.shape).encode())
        h.update(np.ascontiguousarray(left).data)
        h.update(np.ascontiguousarray(right).data)
        return h.hexdigest()

    def path(self, key: str) -> Path:
        assert self.directory is not None
        return self.directory / key[:2] / f"{key}.png"

    def get(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """The proxies of the pair (H, W, 3) uint8 RGB, from the cache or computed (and stored)."""
        key = self.key(left, right)
        path = self.path(key) if self.directory is not None else None
        if path is not None and path.is_file():
            cached = self._read(path, key, (2 * left.shape[0], left.shape[1]))
            if cached is not None:
                return decode_proxies(cached)
            # unreadable, foreign or damaged entry: recomputed and rewritten below
        encoded = encode_proxies(np.stack(proxy_disparities(left, right, self.cfg)))
        if path is not None:
            ok, data = cv2.imencode(".png", encoded)
            if ok:
                try:
                    path.parent.mkdir(parents=True, exist_ok=True)
                    with atomic_path(path) as tmp:
                        Path(tmp).write_bytes(add_text(data.tobytes(), CHECKSUM_TEXT, entry_checksum(key, encoded)))
                except OSError as err:
                    raise cache_write_error(err, path) from None
        return decode_proxies(encoded)

    @staticmethod
    def _read(path: Path, key: str, shape: tuple[int, int]) -> np.ndarray | None:
        """The entry's (2H, W) uint16 pixels if they decode with `shape` and match their checksum, else
        None (a warning names a file that decodes but fails its checksum)."""
        try:
            data = path.read_bytes()
        except OSError:
            return None  # unreadable: recomputed, as one that does not decode
        try:
            cached = decode_png(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED, path)  # libpng kept quiet
        except FrameError:
            return None
        if cached.dtype != np.uint16 or cached.shape != shape:
            return None
        if read_text(data, CHECKSUM_TEXT) != entry_checksum(key, cached):
            print(f"warning: {path}: proxy cache entry fails its checksum (damaged, another frame's, or from an "
                  "older qseg); recomputed", file=sys.stderr)
            return None
        return cached
