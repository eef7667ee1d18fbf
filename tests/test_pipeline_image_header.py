"""Issue 21 items 6 and 17: one pixel budget for every image reader, checked on the file's header
before anything decodes it, and for --resize."""

from __future__ import annotations

import struct
import zlib

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from labels.config import LabelConfig
from labels.errors import FrameError, LabelConfigError
from labels.geometry import MAX_IMAGE_PIXELS
from pipeline.cli import main
from pipeline.base.image_header import check_image_file, header_size
from pipeline.base.pngio import read_rgb
from pipeline.synth import SynthConfig, write_synth
from tests._faults_helpers import one_line_error


def crafted_png(width: int, height: int) -> bytes:
    """A PNG whose IHDR claims width x height (8-bit grey) over one short IDAT: a file of a few
    bytes that a decoder would allocate width * height bytes for."""
    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def crafted_jpeg(width: int, height: int) -> bytes:
    """SOI, an APP0 segment, then a baseline SOF0 claiming width x height."""
    app0 = b"\xff\xe0" + struct.pack(">H", 16) + b"JFIF\0\x01\x01\0\0\x01\0\x01\0\0"
    sof = b"\xff\xc0" + struct.pack(">HBHHB", 11, 8, height, width, 1) + b"\x01\x11\x00"
    return b"\xff\xd8" + app0 + sof + b"\xff\xd9"


@pytest.mark.parametrize("ext", [".png", ".jpg", ".bmp", ".ppm"])
def test_header_size_of_real_encodings(ext):
    image = np.zeros((37, 53, 3), np.uint8)
    ok, data = cv2.imencode(ext, image)
    assert ok
    assert header_size(data.tobytes()) == (53, 37)


def test_header_size_of_crafted_headers_and_garbage():
    assert header_size(crafted_png(100000, 100000)) == (100000, 100000)
    assert header_size(crafted_jpeg(30000, 20000)) == (30000, 20000)
    assert header_size(b"not an image at all") is None
    assert header_size(b"\xff\xd8\xff\xda\x00\x08") is None  # a scan before any frame header


@pytest.mark.parametrize("data, fragment", [
    (crafted_png(12000, 12000), "over the pixel budget"),
    (crafted_png(20000, 20000), "each side must be within"),
    (crafted_png(100000, 100000), "each side must be within"),
    (crafted_jpeg(30000, 30000), "each side must be within"),
], ids=["png-144Mpx", "png-20000", "png-100000", "jpeg-30000"])
def test_a_header_over_the_budget_is_refused_before_decoding(tmp_path, data, fragment):
    path = tmp_path / "big.png"
    path.write_bytes(data)
    with pytest.raises(FrameError, match=f"big.png: its header says .*{fragment}"):
        check_image_file(path)
    if data.startswith(b"\x89PNG"):
        with pytest.raises(FrameError, match=f"big.png: its header says .*{fragment}"):
            read_rgb(path)  # main: cv2 allocated 400 MB, or raised cv2.error for 100000x100000


def test_resize_over_the_budget_is_refused():
    with pytest.raises(LabelConfigError, match="resize 100000x100000 px: each side must be within"):
        LabelConfig(resize=(100000, 100000))
    with pytest.raises(LabelConfigError, match="over the pixel budget"):
        LabelConfig(resize=(16384, 16384))
    assert 16384 * 16384 > MAX_IMAGE_PIXELS
    LabelConfig(resize=(1216, 352))


def test_labels_resize_100000_is_one_line(tmp_path):
    root = tmp_path / "k"
    write_synth(root, SynthConfig(frames=1, layout="stereo2015", width=64, height=32, seed=0), progress=False)
    result = CliRunner().invoke(main, ["labels", str(root), "--out", str(tmp_path / "out"), "--depth", "gt",
                                       "--resize", "100000x100000", "--no-progress"])
    one_line_error(result, "resize 100000x100000 px: each side must be within")  # main: cv2 traceback
    assert not (tmp_path / "out").exists()
