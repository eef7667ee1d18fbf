"""The spatial-prior baseline: every pixel gets the class it has most often in the training labels.

A fixed-rig street camera sees ground at the bottom and far things near the horizon in almost every
frame, so "the average street" already scores something; a network has learnt from the image only
what it scores above this map (KITTI's road benchmark reports the same kind of baseline).

    votes = class_votes(labels, num_classes=4)     # (C, H, W) int64 counts, ignore (255) left out
    prior = majority_map(votes)                    # (H, W) uint8; a pixel never labelled -> the
                                                   # most frequent class overall (never 255)
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from labels.classes import IGNORE

__all__ = ["class_votes", "majority_map", "spatial_prior"]


def class_votes(labels: Iterable[np.ndarray], num_classes: int = 4) -> np.ndarray:
    """(num_classes, H, W) int64: per pixel, how many label maps give it each class.  Every map must
    have the same (H, W); values other than 0..num_classes-1 and 255 raise ValueError."""
    votes = None
    for k, label in enumerate(labels):
        label = np.asarray(label)
        if label.ndim != 2:
            raise ValueError(f"label map {k}: expected (H, W), got shape {label.shape}")
        if votes is None:
            votes = np.zeros((num_classes, *label.shape), dtype=np.int64)
        elif label.shape != votes.shape[1:]:
            raise ValueError(f"label map {k} is {label.shape[1]}x{label.shape[0]}, the first was "
                             f"{votes.shape[2]}x{votes.shape[1]}")
        bad = (label != IGNORE) & (label >= num_classes)
        if bad.any():
            raise ValueError(f"label map {k} holds value {int(label[bad][0])}: not a class of "
                             f"0..{num_classes - 1} or {IGNORE}")
        for c in range(num_classes):
            votes[c] += label == c
    if votes is None:
        raise ValueError("no label map given")
    return votes


def majority_map(votes: np.ndarray) -> np.ndarray:
    """(H, W) uint8 argmax of (C, H, W) votes; ties go to the lower class id; a pixel with no vote
    gets the class with the most votes over the whole image."""
    votes = np.asarray(votes)
    out = votes.argmax(0).astype(np.uint8)
    empty = votes.sum(0) == 0
    if empty.any():
        out[empty] = np.uint8(votes.reshape(votes.shape[0], -1).sum(1).argmax())
    return out


def spatial_prior(labels: Iterable[np.ndarray], num_classes: int = 4) -> np.ndarray:
    """majority_map(class_votes(labels)): the per-pixel majority class of the label maps."""
    return majority_map(class_votes(labels, num_classes))
