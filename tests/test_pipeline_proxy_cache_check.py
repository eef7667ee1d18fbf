"""Issue 31 (smaller items): proxy-cache entries check themselves.

Each entry carries the sha256 of its key and pixels; an entry that fails it (another frame's PNG
copied in its place, a zeroed file, one from before the checksum) is recomputed and rewritten,
never used as a training target."""

from __future__ import annotations

import shutil

import cv2
import numpy as np
import pytest

import pipeline.depth.proxy_cache as proxy_module
from pipeline.depth.proxy_cache import ProxyCache
from stereonet.proxy import proxy_disparities
from stereonet.sgbm import SgbmConfig

from _stereonet_helpers import make_frame

CFG = SgbmConfig(num_disparities=32)


@pytest.fixture
def frames():
    return make_frame(48, 96, seed=1, d_far=3, d_near=8, boxes=1), make_frame(48, 96, seed=2, d_far=4, d_near=9, boxes=2)


@pytest.fixture
def calls(monkeypatch):
    found = []
    real = proxy_module.proxy_disparities
    monkeypatch.setattr(proxy_module, "proxy_disparities", lambda *a: found.append(1) or real(*a))
    return found


def exact(frame) -> np.ndarray:
    return np.stack(proxy_disparities(frame.left, frame.right, CFG))


def entry(cache: ProxyCache, frame):
    return cache.path(cache.key(frame.left, frame.right))


def test_a_swapped_entry_is_recomputed_not_used(tmp_path, frames, calls, capfd):
    a, b = frames
    cache = ProxyCache(tmp_path / "cache", CFG)
    cache.get(a.left, a.right)
    cache.get(b.left, b.right)
    assert len(calls) == 2
    shutil.copyfile(entry(cache, b), entry(cache, a))  # b's targets under a's key
    got = ProxyCache(tmp_path / "cache", CFG).get(a.left, a.right)
    np.testing.assert_array_equal(got, exact(a))
    assert len(calls) == 3
    assert "fails its checksum" in capfd.readouterr().err
    # rewritten: the next read is a hit with a's targets
    np.testing.assert_array_equal(ProxyCache(tmp_path / "cache", CFG).get(a.left, a.right), exact(a))
    assert len(calls) == 3


def test_a_zeroed_entry_is_recomputed(tmp_path, frames, calls):
    a, _b = frames
    cache = ProxyCache(tmp_path / "cache", CFG)
    cache.get(a.left, a.right)
    path = entry(cache, a)
    assert cv2.imwrite(str(path), np.zeros((2 * a.left.shape[0], a.left.shape[1]), np.uint16))
    np.testing.assert_array_equal(cache.get(a.left, a.right), exact(a))
    assert len(calls) == 2


def test_a_good_entry_is_a_hit_and_its_png_reads_in_stock_decoders(tmp_path, frames, calls):
    a, _b = frames
    cache = ProxyCache(tmp_path / "cache", CFG)
    first = cache.get(a.left, a.right)
    again = ProxyCache(tmp_path / "cache", CFG).get(a.left, a.right)
    np.testing.assert_array_equal(first, again)
    assert len(calls) == 1
    png = cv2.imread(str(entry(cache, a)), cv2.IMREAD_UNCHANGED)
    assert png.dtype == np.uint16 and png.shape == (2 * a.left.shape[0], a.left.shape[1])
