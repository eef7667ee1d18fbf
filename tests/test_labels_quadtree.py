"""Quadtree compiler: node counts by hand, and round trips on random and adversarial maps."""

from __future__ import annotations

import numpy as np
import pytest

from labels.quadtree import (
    IGNORE, MIXED, QuadtreeError, class_counts, compile_quadtree, decode_quadtree, level_counts,
)


def assert_round_trip(label: np.ndarray, num_levels: int) -> list:
    levels = compile_quadtree(label, num_levels)
    decoded = decode_quadtree(levels, *label.shape)
    valid = label != IGNORE
    np.testing.assert_array_equal(decoded[valid], label[valid])
    # A pixel decodes to ignore only where its leaf holds no valid pixel at all.
    assert (label[decoded == IGNORE] == IGNORE).all()
    assert [lv.level for lv in levels] == list(range(num_levels - 1, -1, -1))
    assert not (levels[-1].value == MIXED).any()
    _, _, area = level_counts(levels)
    assert area.sum() == label.size
    for lv in levels:
        assert lv.yx.dtype == np.int32 and lv.value.dtype == np.uint8
        key = lv.yx[:, 0].astype(np.int64) * 100000 + lv.yx[:, 1]
        assert (np.diff(key) > 0).all(), "nodes must be unique and row-major"
    return levels


def test_one_odd_pixel_by_hand():
    label = np.zeros((4, 4), np.uint8)
    label[0, 0] = 1
    q2, q1, q0 = compile_quadtree(label, num_levels=3)
    assert q2.yx.tolist() == [[0, 0]] and q2.value.tolist() == [MIXED]
    assert q1.yx.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]]
    assert q1.value.tolist() == [MIXED, 0, 0, 0]
    assert q0.yx.tolist() == [[0, 0], [0, 1], [1, 0], [1, 1]]
    assert q0.value.tolist() == [1, 0, 0, 0]
    nodes, leaves, area = level_counts([q2, q1, q0])
    assert nodes.tolist() == [1, 4, 4] and leaves.tolist() == [0, 3, 4] and area.tolist() == [0, 12, 4]


def test_ignore_rules_by_hand():
    # 4x4, two levels (cells of 2x2 at Q1):
    #   top-left all ignore -> ignore leaf; top-right class 2 with one ignore pixel -> pure 2;
    #   bottom-left 0/3 -> mixed; bottom-right class 1 -> pure 1.
    label = np.array([
        [255, 255, 2, 255],
        [255, 255, 2, 2],
        [0, 3, 1, 1],
        [255, 0, 1, 1],
    ], np.uint8)
    q1, q0 = compile_quadtree(label, num_levels=2)
    assert q1.value.tolist() == [IGNORE, 2, MIXED, 1]
    assert q0.yx.tolist() == [[2, 0], [2, 1], [3, 0], [3, 1]]
    assert q0.value.tolist() == [0, 3, IGNORE, 0]
    decoded = decode_quadtree([q1, q0], 4, 4)
    assert decoded[0, 3] == 2 and decoded[0, 0] == IGNORE and decoded[3, 0] == IGNORE


def test_all_one_class_is_one_node_per_coarse_cell():
    label = np.full((64, 96), 3, np.uint8)
    levels = assert_round_trip(label, 6)
    nodes, leaves, _ = level_counts(levels)
    assert nodes.tolist() == [6, 0, 0, 0, 0, 0] and leaves.tolist() == [6, 0, 0, 0, 0, 0]


def test_all_ignore():
    label = np.full((32, 32), IGNORE, np.uint8)
    levels = assert_round_trip(label, 6)
    assert levels[0].value.tolist() == [IGNORE] and sum(len(lv) for lv in levels) == 1
    assert (decode_quadtree(levels, 32, 32) == IGNORE).all()


def test_checkerboard_splits_to_pixels():
    yy, xx = np.mgrid[:32, :64]
    label = ((yy + xx) % 2).astype(np.uint8)
    levels = assert_round_trip(label, 6)
    nodes, leaves, _ = level_counts(levels)
    # Every cell is mixed down to Q1, so node counts grow by 4 per level and only Q0 has leaves.
    assert nodes.tolist() == [2, 8, 32, 128, 512, 2048]
    assert leaves.tolist() == [0, 0, 0, 0, 0, 2048]


def test_single_pixel_islands():
    label = np.zeros((64, 64), np.uint8)
    label[5, 7] = 2
    label[40, 63] = 1
    label[63, 0] = IGNORE  # an ignore pixel alone does not split anything
    levels = assert_round_trip(label, 6)
    nodes, _, _ = level_counts(levels)
    # Q5: 4 cells, two mixed -> Q4: 8, two mixed -> ... each level 8 nodes.
    assert nodes.tolist() == [4, 8, 8, 8, 8, 8]


@pytest.mark.parametrize("seed", range(5))
def test_random_maps_round_trip(seed):
    rng = np.random.default_rng(seed)
    h, w = 32 * rng.integers(1, 4), 32 * rng.integers(1, 5)
    # Blocky random maps (so that every level has leaves) with scattered ignore pixels.
    block = int(rng.choice([1, 2, 4, 8]))
    coarse = rng.integers(0, 4, size=(h // block, w // block)).astype(np.uint8)
    label = coarse.repeat(block, 0).repeat(block, 1)
    label[rng.random((h, w)) < 0.2] = IGNORE
    assert_round_trip(label, 6)
    assert_round_trip(label, 3)


def test_class_counts():
    label = np.array([[0, 1, 1, 255], [3, 3, 3, 2]], np.uint8)
    assert class_counts(label).tolist() == [1, 2, 1, 3, 1]


@pytest.mark.parametrize("label, message", [
    (np.zeros((30, 32), np.uint8), "multiple"),
    (np.zeros((32, 32), np.int32), "uint8"),
    (np.full((32, 32), 7, np.uint8), "value 7"),
])
def test_bad_maps_are_refused(label, message):
    with pytest.raises(QuadtreeError, match=message):
        compile_quadtree(label, 6)
