"""Per-class weights of the training loss from the training labels' class frequencies.

Real street scenes are mostly ground and far; the close class (what obstacle avoidance needs) covers
a few percent of the pixels, and an unweighted cross-entropy learns to never predict it.  A weight
(frequency / mean frequency) ** -power lifts the rare classes (power 0.5: inverse square root, 1:
inverse frequency), capped at `max_weight` so a class seen a handful of times cannot dominate.

    counts = label_class_counts(labels, 4)            # pixels per class, ignore (255) left out
    weights = balance_weights(counts, power=0.5)      # (4,) float, mean-normalised before the cap
    loss_weights(weights)                             # + the quadtree's "mixed" output at 1.0
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from labels.classes import IGNORE

__all__ = ["label_class_counts", "balance_weights", "loss_weights", "MIXED_WEIGHT"]

# The quadtree heads' fifth output ("mixed": the node is split further) is a structure decision, not
# a class: it keeps weight 1 whatever the class weights are.
MIXED_WEIGHT = 1.0


def label_class_counts(labels: Iterable[np.ndarray], num_classes: int) -> np.ndarray:
    """(num_classes,) int64 pixel counts of classes 0..num_classes-1 over label maps; 255 is ignored
    and any other value >= num_classes raises ValueError naming it."""
    counts = np.zeros(num_classes, dtype=np.int64)
    for label in labels:
        label = np.asarray(label)
        valid = label[label != IGNORE]
        if valid.size and int(valid.max()) >= num_classes:
            raise ValueError(f"label value {int(valid.max())} is not a class of 0..{num_classes - 1} or {IGNORE}")
        counts += np.bincount(valid.ravel().astype(np.int64), minlength=num_classes)[:num_classes]
    return counts


def balance_weights(counts: np.ndarray, power: float = 0.5, max_weight: float = 10.0) -> np.ndarray:
    """(C,) float64 weights (f_c / mean f) ** -power, capped at max_weight; a class never seen gets
    max_weight (it cannot be learnt, but it must not be 0 either).  power 0 gives all ones."""
    counts = np.asarray(counts, dtype=np.float64)
    if counts.ndim != 1 or counts.size == 0 or (counts < 0).any() or counts.sum() <= 0:
        raise ValueError(f"class counts {counts.tolist()}: need non-negative counts, not all 0")
    if power < 0 or max_weight < 1:
        raise ValueError(f"power={power}, max_weight={max_weight}: need power >= 0 and max_weight >= 1")
    freq = counts / counts.sum()
    ratio = freq / freq.mean()
    with np.errstate(divide="ignore"):
        w = np.where(ratio > 0, ratio ** -power, np.inf)
    return np.minimum(w, max_weight)


def loss_weights(class_weights: Iterable[float]) -> list[float]:
    """The cross-entropy weight vector of the quadtree heads: the classes', then "mixed" at 1.0."""
    return [float(w) for w in class_weights] + [MIXED_WEIGHT]
