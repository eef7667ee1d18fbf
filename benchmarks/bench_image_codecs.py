"""What storing a real 1216x352 camera image costs under each encoding a shard could use.

The 20 KITTI odometry left images of ../shared/realdata (sequence 00), cropped as the label stage
crops them (bottom rows, centred).  Per encoding: median thread-CPU ms per image and mean KB.  The
baseline is the shard's encoding before (zlib level 1 + Fletcher-32); `stored` is the default now
(raw bytes + Fletcher-32).  Also the checksum and the per-frame class counts, before and now.
Prints a table and writes benchmarks/out/image_codecs.json.  Usage (~20 s):
    flock /tmp/qseg-heavy.lock python benchmarks/bench_image_codecs.py
"""

from __future__ import annotations

import json
import time
import zlib
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from bench_labels import chunk_before, class_counts_before, fletcher32_before
from labels.quadtree import class_counts
from pipeline import __version__
from pipeline.shards.codec import encode_chunk, fletcher32
from real_frames import ODOMETRY_ROOT

OUT = Path(__file__).resolve().parent / "out" / "image_codecs.json"
WIDTH, HEIGHT = 1216, 352


def real_images() -> list[np.ndarray]:
    """(352, 1216, 3) uint8 RGB crops of the odometry left images."""
    folder = ODOMETRY_ROOT / "dataset" / "sequences" / "00" / "image_2"
    paths = sorted(folder.glob("*.png"))
    if not paths:
        raise SystemExit(f"{folder}: the real KITTI odometry frames are not beside the repo")
    out = []
    for path in paths:
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        h, w = bgr.shape[:2]
        x0 = (w - WIDTH) // 2
        out.append(np.ascontiguousarray(bgr[h - HEIGHT:, x0:x0 + WIDTH, ::-1]))
    return out


def deflate(level: int, strategy: int) -> Callable[[np.ndarray], bytes]:
    def run(image: np.ndarray) -> bytes:
        c = zlib.compressobj(level, zlib.DEFLATED, 15, 9, strategy)
        packed = c.compress(image.tobytes()) + c.flush()
        return packed + fletcher32(packed).to_bytes(4, "little")
    return run


def png(level: int, strategy: int) -> Callable[[np.ndarray], bytes]:
    params = [cv2.IMWRITE_PNG_COMPRESSION, level, cv2.IMWRITE_PNG_STRATEGY, strategy]
    return lambda image: cv2.imencode(".png", image[..., ::-1], params)[1].tobytes()


CODECS: dict[str, Callable[[np.ndarray], bytes]] = {
    "before: zlib 1 + fletcher32 (int64)": lambda im: chunk_before(im, 1),
    "zlib 1 + fletcher32": lambda im: encode_chunk(im, 1),
    "zlib 1 huffman-only + fletcher32": deflate(1, zlib.Z_HUFFMAN_ONLY),
    "zlib 1 rle + fletcher32": deflate(1, zlib.Z_RLE),
    "PNG level 1 (cv2)": png(1, cv2.IMWRITE_PNG_STRATEGY_DEFAULT),
    "PNG level 1 huffman-only (cv2)": png(1, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY),
    "stored: raw + fletcher32 (default)": lambda im: encode_chunk(im, None),
}


def cpu_ms(fn: Callable, items: list) -> tuple[float, list]:
    times, outs = [], []
    for item in items:
        start = time.thread_time()
        outs.append(fn(item))
        times.append(time.thread_time() - start)
    return float(np.median(times) * 1e3), outs


def main() -> None:
    images = real_images()
    rows = {}
    for name, codec in CODECS.items():
        ms, outs = cpu_ms(codec, images)
        rows[name] = {"cpu_ms": ms, "kb": float(np.mean([len(o) for o in outs]) / 1e3)}
    raw = [im.tobytes() for im in images]
    # Stand-in maps for the class counts: the image's first channel quantised to 0..3 and 255.
    maps = [np.where(im[..., 0] > 250, 255, im[..., 0] >> 6).astype(np.uint8) for im in images]
    extra = {"checksum before (int64), raw image": cpu_ms(fletcher32_before, raw)[0],
             "checksum now (blocked), raw image": cpu_ms(fletcher32, raw)[0],
             "class counts before (np.bincount)": cpu_ms(class_counts_before, maps)[0],
             "class counts now": cpu_ms(class_counts, maps)[0]}
    print(f"{len(images)} real images, {WIDTH}x{HEIGHT}, raw {WIDTH * HEIGHT * 3 / 1e3:.0f} KB; thread CPU, median")
    print(f"{'encoding':<40}{'ms':>8}{'KB':>8}")
    for name, row in rows.items():
        print(f"{name:<40}{row['cpu_ms']:>8.1f}{row['kb']:>8.0f}")
    for name, value in extra.items():
        print(f"{name:<40}{value:>8.2f}")
    OUT.parent.mkdir(parents=True, exist_ok=True)
    OUT.write_text(json.dumps({"qseg_version": __version__, "images": len(images), "encodings": rows,
                               "other_ms": extra}, indent=1) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
