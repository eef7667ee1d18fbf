"""Metrics of the paper's tables against hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from labels.metrics import IGNORE, confusion_matrix, confusion_percent_by_row, iou_per_class, level_distribution, mean_iou, pixel_accuracy
from train.evaluate import leaf_area
from train.model import LevelOutput, QuadtreeOutput
from train.paint import paint


def test_confusion_and_iou_by_hand():
    ref = np.array([[0, 0, 1, 1], [2, 2, 3, IGNORE]])
    pred = np.array([[0, 1, 1, 1], [2, 0, 3, 0]])  # the last pixel is ignored whatever it says
    c = confusion_matrix(pred, ref)
    assert c.shape == (5, 4) and c.sum() == 7
    assert c[0, 0] == 1 and c[1, 0] == 1 and c[1, 1] == 2 and c[2, 2] == 1 and c[0, 2] == 1 and c[3, 3] == 1
    # ground: TP 1, FP 1 (a middle pixel), FN 1 (predicted close) -> 1/3; close: 2/3; middle: 1/2; far: 1
    np.testing.assert_allclose(iou_per_class(c), [1 / 3, 2 / 3, 1 / 2, 1.0])
    assert mean_iou(c) == pytest.approx((1 / 3 + 2 / 3 + 1 / 2 + 1) / 4)
    assert pixel_accuracy(c) == pytest.approx(5 / 7)
    pct = confusion_percent_by_row(c)  # rows = prediction: of the 2 pixels predicted ground, 1 is middle
    np.testing.assert_allclose(pct[0], [50, 0, 50, 0])
    np.testing.assert_allclose(pct[1], [100 / 3, 200 / 3, 0, 0])
    assert np.isnan(pct[4]).all()


def test_unknown_prediction_counts_against_the_class_and_absent_class_is_nan():
    ref = np.array([0, 0, 0, 3])
    pred = np.array([0, 255, 4, 3])
    c = confusion_matrix(pred, ref)
    assert c[4, 0] == 2
    iou = iou_per_class(c)
    assert iou[0] == pytest.approx(1 / 3) and np.isnan(iou[1]) and np.isnan(iou[2]) and iou[3] == 1
    assert mean_iou(c) == pytest.approx((1 / 3 + 1) / 2)


def test_bad_reference_rejected():
    with pytest.raises(ValueError, match="reference values"):
        confusion_matrix(np.zeros(3), np.array([0, 7, 1]))
    with pytest.raises(ValueError, match="shape"):
        confusion_matrix(np.zeros(3), np.zeros(4))


def _logits(values):
    out = torch.full((len(values), 5), -5.0)
    out[torch.arange(len(values)), torch.tensor(values)] = 5.0
    return out


def test_hand_made_quadtree_prediction_painted_and_scored():
    """A 32x64 image: Q5 has 2 cells; the left is 'ground', the right 'mixed', split at Q4 into
    four 16x16 cells (close, far, ground, ground); everything else at Q4..Q0 is absent."""
    levels = [LevelOutput(5, torch.tensor([[0, 0, 0], [0, 0, 1]]), _logits([0, 4])),
              LevelOutput(4, torch.tensor([[0, 0, 2], [0, 0, 3], [0, 1, 2], [0, 1, 3]]), _logits([1, 3, 0, 0]))]
    levels += [LevelOutput(lv, torch.zeros((0, 3), dtype=torch.long), torch.zeros((0, 5))) for lv in (3, 2, 1, 0)]
    out = QuadtreeOutput(levels, 1, (32, 64))
    pred = paint(out, 1, 32, 64).numpy()[0]
    ref = np.zeros((32, 64), np.uint8)
    ref[:16, 32:48] = 1   # close where predicted close
    ref[:16, 48:] = 1     # close where predicted far: 256 px wrong
    ref[:, :8] = IGNORE   # 256 ignore pixels inside the left cell
    c = confusion_matrix(pred, ref)
    assert c[0, 0] == 32 * 32 - 256 + 512 and c[1, 1] == 256 and c[3, 1] == 256 and c.sum() == 2048 - 256
    np.testing.assert_allclose(iou_per_class(c)[:2], [1.0, 0.5])
    area, nodes = leaf_area(levels, predicted=True)
    np.testing.assert_array_equal(area, [1024, 1024, 0, 0, 0, 0])
    np.testing.assert_array_equal(nodes, [2, 4, 0, 0, 0, 0])
    np.testing.assert_allclose(level_distribution(area), [50, 50, 0, 0, 0, 0])
