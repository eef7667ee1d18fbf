"""labels.ground_score: the ground class against a human road map, on hand-made arrays whose
IoU, recall, precision and sidewalk / terrain shares are counted by hand in the comments."""

from __future__ import annotations

import math

import numpy as np
import pytest

from labels.ground_score import (GroundCounts, GroundScoreError, ground_counts, human_road_from_mask,
                                 human_road_from_semantic, mean_scores)

U8 = np.uint8


def test_semantic_map_scores_counted_by_hand():
    # Cityscapes ids: 7 road, 8 sidewalk, 9 parking, 22 terrain, 26 car, 0 unlabelled.
    semantic = np.array([[7, 7, 8, 8],
                         [9, 22, 26, 0]], U8)
    label = np.array([[0, 1, 0, 2],       # 0 ground, 1..3 obstacles, 255 ignore
                      [0, 0, 255, 0]], U8)
    c = ground_counts(label, human_road_from_semantic(semantic))
    # scored: 6 pixels (the car under our ignore is left out, the unlabelled pixel never counts);
    # road = (0,0) (0,1) (1,0): ground on (0,0) (1,0), missed (0,1); ground elsewhere: (0,2) (1,1).
    assert (c.ground_road, c.ground_other, c.road_missed, c.scored, c.ignored) == (2, 2, 1, 6, 1)
    assert c.iou == pytest.approx(2 / 5)
    assert c.recall == pytest.approx(2 / 3)
    assert c.precision == pytest.approx(2 / 4)
    assert c.sidewalk_share == pytest.approx(1 / 2)   # sidewalk (0,2) ground, (0,3) middle
    assert c.terrain_share == pytest.approx(1.0)      # terrain (1,1) ground
    assert c.ignored_share == pytest.approx(1 / 7)
    assert not c.road_only


def test_parking_is_road_and_unlabelled_is_never_scored():
    semantic = np.array([[9, 9, 0, 0]], U8)
    label = np.array([[0, 0, 0, 1]], U8)  # ground on two parking pixels, and on one unlabelled one
    c = ground_counts(label, human_road_from_semantic(semantic))
    assert (c.iou, c.recall, c.precision, c.scored, c.ignored) == (1.0, 1.0, 1.0, 2, 0)
    assert math.isnan(c.sidewalk_share) and math.isnan(c.terrain_share)  # no such pixels


def test_road_mask_is_flagged_and_knows_no_sidewalk():
    mask = np.array([[1, 1, 0, 255, 0]], U8)  # 1 road, 0 other, 255 not labelled
    label = np.array([[0, 255, 0, 0, 3]], U8)
    c = ground_counts(label, human_road_from_mask(mask))
    # scored (0,0) road+ground, (0,2) other+ground, (0,4) other+far; (0,1) ignore left out.
    assert (c.ground_road, c.ground_other, c.road_missed, c.scored, c.ignored) == (1, 1, 0, 3, 1)
    assert (c.iou, c.recall, c.precision) == (0.5, 1.0, 0.5)
    assert c.road_only and c.sidewalk == c.terrain == 0 and math.isnan(c.sidewalk_share)


def test_no_ground_and_no_road_give_nan_not_a_division_error():
    c = ground_counts(np.array([[1, 2]], U8), human_road_from_semantic(np.array([[26, 26]], U8)))
    assert math.isnan(c.iou) and math.isnan(c.recall) and math.isnan(c.precision)


@pytest.mark.parametrize("mask, message", [(np.array([[0, 2]], U8), "holds value 2"),
                                           (np.zeros((2, 2), np.uint16), "got uint16"),
                                           (np.zeros((2, 2, 3), U8), r"got uint8 \(2, 2, 3\)")])
def test_bad_road_masks_are_refused(mask, message):
    with pytest.raises(GroundScoreError, match=message):
        human_road_from_mask(mask)


def test_sizes_must_agree():
    with pytest.raises(GroundScoreError, match="4x2 and human map 3x2 differ"):
        ground_counts(np.zeros((2, 4), U8), human_road_from_semantic(np.full((2, 3), 7, U8)))


def _counts(tp, fp, fn, sidewalk=0, sidewalk_ground=0, road_only=False):
    return GroundCounts(tp, fp, fn, sidewalk, sidewalk_ground, 0, 0, tp + fp + fn + sidewalk, 0, road_only)


def test_mean_weighs_frames_equally_and_leaves_road_masks_out_of_iou():
    a = _counts(3, 1, 0, sidewalk=4, sidewalk_ground=1)  # IoU 0.75, recall 1, precision 0.75, sidewalk 0.25
    b = _counts(1, 0, 1)                                  # IoU 0.5, recall 0.5, precision 1, no sidewalk
    mask = _counts(1, 9, 0, road_only=True)               # IoU 0.1 flagged, recall 1
    m = mean_scores([a, b, mask])
    assert m["iou"] == pytest.approx((0.75 + 0.5) / 2)
    assert m["precision"] == pytest.approx((0.75 + 1.0) / 2)
    assert m["recall"] == pytest.approx((1 + 0.5 + 1) / 3)
    assert m["sidewalk_as_ground"] == pytest.approx(0.25)  # the only frame with a sidewalk
    assert math.isnan(m["terrain_as_ground"])
    assert math.isnan(mean_scores([mask])["iou"])
