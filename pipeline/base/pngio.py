"""PNG reading and writing as KITTI stores it: RGB images, and uint16 maps scaled by 256.

`png_size` checks a file without decoding it (signature, header, the closing IEND chunk), so a scan
over tens of thousands of frames can refuse truncated files cheaply; the readers also refuse a
header over the pixel budget (`labels.geometry.MAX_IMAGE_PIXELS`) before decoding.  RGB frames may
also be JPEG (KITTI raw converted as monodepth2 does): `image_size` and `read_rgb` take both, by file
suffix (a JPEG whose compressed data libjpeg warns about fails: `pipeline.base.jpeg_decode`);
uint16 maps (GT) are PNG only.  Writes are deterministic (fixed
compression level) and atomic (temporary name, then rename).
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from labels.errors import FrameError
from labels.geometry import image_size_problem
from pipeline.base.io_utils import atomic_path
from pipeline.base.jpeg_decode import decode_jpeg
from pipeline.base.png_decode import read_png
from pipeline.base.jpeg_header import JPEG_SUFFIXES, jpeg_size

__all__ = [
    "png_size", "image_size", "read_rgb", "read_uint16_scaled", "write_rgb", "write_uint16_scaled", "write_gray",
    "PNG_COMPRESSION",
]

_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"
# Fixed zlib level: the same array gives the same bytes (same-seed synthetic scenes are byte-identical).
PNG_COMPRESSION = 3


def png_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) from the PNG header; FrameError naming the file if it is missing, not a PNG
    or truncated (no IEND chunk at the end)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(24)
            f.seek(0, os.SEEK_END)
            size = f.tell()
            f.seek(max(0, size - len(_IEND)))
            tail = f.read()
    except FileNotFoundError:
        raise FrameError(f"{path}: file not found") from None
    except OSError as exc:
        raise FrameError(f"{path}: cannot read ({exc.strerror})") from None
    if len(head) < 24 or head[:8] != _SIGNATURE or head[12:16] != b"IHDR":
        raise FrameError(f"{path}: not a PNG file")
    if tail != _IEND:
        raise FrameError(f"{path}: truncated PNG (no IEND chunk at the end)")
    width, height = struct.unpack(">II", head[16:24])
    return int(width), int(height)


def _is_jpeg(path: Path) -> bool:
    return path.suffix.lower() in JPEG_SUFFIXES


def image_size(path: str | os.PathLike) -> tuple[int, int]:
    """(width, height) of a PNG, or of a JPEG (`.jpg`/`.jpeg`), checked without decoding; FrameError."""
    path = Path(path)
    return jpeg_size(path) if _is_jpeg(path) else png_size(path)


def _imread(path: Path, flags: int) -> np.ndarray:
    jpeg = _is_jpeg(path)
    problem = image_size_problem(*(jpeg_size if jpeg else png_size)(path))
    if problem:  # the pixel budget, before cv2 allocates what the header claims
        raise FrameError(f"{path}: its header says {problem}; not decoded")
    if jpeg:
        # A JPEG's EXIF orientation is ignored: KITTI frames are stored as captured, and the pixels must
        # keep the size its header gave the scan.  libjpeg's warnings (damaged data) fail the read.
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise FrameError(f"{path}: cannot read ({exc.strerror or exc})") from None
        return decode_jpeg(data, flags | cv2.IMREAD_IGNORE_ORIENTATION, path)
    return read_png(path, flags)  # libpng's complaint in the error, not a bare line on stderr


def read_rgb(path: str | os.PathLike) -> np.ndarray:
    """(H, W, 3) uint8 RGB from a PNG or JPEG (by suffix; grey images are expanded to three channels)."""
    image = _imread(Path(path), cv2.IMREAD_COLOR)
    return np.ascontiguousarray(image[:, :, ::-1])


def read_uint16_scaled(path: str | os.PathLike) -> np.ndarray:
    """KITTI uint16 map (disparity px or depth m) as (H, W) float32 value / 256; 0 stays 0 (invalid)."""
    path = Path(path)
    if _is_jpeg(path):
        raise FrameError(f"{path}: a uint16 map must be a PNG, not a JPEG")
    raw = _imread(path, cv2.IMREAD_UNCHANGED)
    if raw.ndim != 2 or raw.dtype != np.uint16:
        raise FrameError(f"{path}: expected a single-channel uint16 PNG, got {raw.dtype} {raw.shape}")
    return raw.astype(np.float32) / np.float32(256.0)


def write_rgb(path: str | os.PathLike, rgb: np.ndarray) -> None:
    """Write (H, W, 3) uint8 RGB as PNG."""
    assert rgb.dtype == np.uint8 and rgb.ndim == 3, (rgb.dtype, rgb.shape)
    _imwrite(Path(path), np.ascontiguousarray(rgb[:, :, ::-1]))


def write_uint16_scaled(path: str | os.PathLike, values: np.ndarray) -> None:
    """Write (H, W) float values (0 or non-finite = invalid) as KITTI uint16 PNG: round(value * 256).

    Values that round to 0 or beyond 65535 / 256 are written as 0 (invalid), never clipped."""
    values = np.asarray(values, dtype=np.float64)
    scaled = np.where(np.isfinite(values), np.round(values * 256.0), 0.0)
    scaled[(scaled < 1) | (scaled > 65535)] = 0
    _imwrite(Path(path), scaled.astype(np.uint16))


def write_gray(path: str | os.PathLike, image: np.ndarray) -> None:
    """Write (H, W) uint8 as a single-channel PNG."""
    assert image.dtype == np.uint8 and image.ndim == 2, (image.dtype, image.shape)
    _imwrite(Path(path), image)


def _imwrite(path: Path, image: np.ndarray) -> None:
    with atomic_path(path) as tmp:
        ok, buf = cv2.imencode(".png", image, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION])
        if not ok:
            raise OSError(f"{path}: PNG encoding failed")
        tmp.write_bytes(buf.tobytes())
