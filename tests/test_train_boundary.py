"""The boundary score (train.boundary): band by hand, IoU on the band by hand, ignore pixels."""

from __future__ import annotations

import numpy as np
import pytest

from labels.metrics import iou_per_class, mean_iou
from train.boundary import boundary_band, boundary_confusion


def test_band_of_a_step_edge_by_hand():
    ref = np.array([[0, 0, 0, 0, 1, 1, 1, 1]], np.uint8)
    np.testing.assert_array_equal(boundary_band(ref, 1)[0], [0, 0, 0, 1, 1, 0, 0, 0])
    np.testing.assert_array_equal(boundary_band(ref, 2)[0], [0, 0, 1, 1, 1, 1, 0, 0])


def test_band_is_chebyshev_square_and_skips_ignore():
    ref = np.zeros((7, 7), np.uint8)
    ref[3, 3] = 2  # one pixel of another class: its 3x3 square (width 1) is the band
    ref[0, :] = 255  # ignore is no boundary and never in the band
    band = boundary_band(ref, 1)
    expected = np.zeros((7, 7), bool)
    expected[2:5, 2:5] = True
    np.testing.assert_array_equal(band, expected)
    assert not boundary_band(np.where(ref == 2, 0, ref).astype(np.uint8), 1).any()  # uniform + ignore


def test_boundary_iou_by_hand():
    ref = np.array([[0, 0, 0, 0, 1, 1, 1, 1]], np.uint8)
    pred = np.array([[0, 0, 0, 1, 1, 1, 1, 1]], np.uint8)  # the edge moved one pixel left
    conf = boundary_confusion(pred, ref, 1)  # band = pixels 3 (ref 0, pred 1) and 4 (ref 1, pred 1)
    assert conf.sum() == 2
    iou = iou_per_class(conf)
    assert iou[0] == 0.0 and iou[1] == pytest.approx(0.5)  # class 1: TP 1 / (pred 2 + ref 1 - 1)
    assert np.isnan(iou[2]) and np.isnan(iou[3])
    assert mean_iou(conf) == pytest.approx(0.25)
    # Batched input: each frame's band on its own, counts add up.
    np.testing.assert_array_equal(boundary_confusion(np.stack([pred, pred])[:, 0], np.stack([ref, ref])[:, 0], 1),
                                  2 * conf)


def test_bad_inputs_named():
    with pytest.raises(ValueError, match="width 0 px"):
        boundary_band(np.zeros((4, 4), np.uint8), 0)
    with pytest.raises(ValueError, match="shape"):
        boundary_confusion(np.zeros((4, 4)), np.zeros((4, 5), np.uint8))
