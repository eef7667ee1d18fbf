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
write the same bytes, and a killed run leaves no half entry.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

import cv2
import numpy as np

from pipeline.base.io_utils import atomic_path, canonical_json
from stereonet.proxy import proxy_disparities
from stereonet.sgbm import SgbmConfig

__all__ = ["ProxyCache", "SUBPIXEL", "encode_proxies", "decode_proxies"]

SUBPIXEL = 16  # SGBM's fixed point: disparities are multiples of 1/16 px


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
        path = self.path(self.key(left, right)) if self.directory is not None else None
        if path is not None and path.is_file():
            cached = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
            if cached is not None and cached.dtype == np.uint16 and cached.shape == (2 * left.shape[0], left.shape[1]):
                return decode_proxies(cached)
            # unreadable or foreign entry: recomputed and rewritten below
        encoded = encode_proxies(np.stack(proxy_disparities(left, right, self.cfg)))
        if path is not None:
            ok, data = cv2.imencode(".png", encoded)
            if ok:
                path.parent.mkdir(parents=True, exist_ok=True)
                with atomic_path(path) as tmp:
                    Path(tmp).write_bytes(data.tobytes())
        return decode_proxies(encoded)
