"""The paper's loss: per level the mean cross-entropy over that level's nodes (Eq. 3), then a
weighted sum over levels (Eq. 4).  Ignore nodes (255) are left out of both sum and count."""

from __future__ import annotations

from typing import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from labels.classes import IGNORE
from train.errors import TrainError

__all__ = ["quadtree_loss", "IGNORE", "LossInputError"]



class LossInputError(TrainError, ValueError):
    """Outputs and targets that do not describe the same nodes."""


def quadtree_loss(output, targets: Sequence, weights: Sequence[float],
                  class_weights: Sequence[float] | None = None) -> tuple[Tensor, Tensor]:
    """total (scalar) and per_level (L,) losses, coarse to fine.

    output: QuadtreeOutput of a teacher-forced forward (`model(images, targets)`), so its nodes are
    the targets' nodes in the same order; targets: LevelTarget per level (coords (N, 3), value (N,)
    int64 in 0..num_classes, 255 ignore); weights: lambda_l per level.  A level without a valid node
    contributes 0.  class_weights: None (every node weighs 1), or one weight per output (the classes,
    then "mixed": train.class_weights.loss_weights); a level is then the weighted mean over its nodes.
    """
    levels = list(output)
    if not (len(levels) == len(targets) == len(weights)):
        raise LossInputError(f"{len(levels)} output levels, {len(targets)} target levels, {len(weights)} weights")
    per_level = []
    for out, tgt in zip(levels, targets):
        if out.level != int(tgt.level) or not torch.equal(out.coords, tgt.coords.to(out.coords.device)):
            raise LossInputError(f"level {tgt.level}: output nodes are not the targets' nodes "
                                 "(run the model with the targets: teacher forcing)")
        value = tgt.value.to(device=out.logits.device, dtype=torch.long)
        valid = int((value != IGNORE).sum())
        if valid == 0:
            per_level.append(out.logits.sum() * 0.0)  # keeps the graph connected; value 0
            continue
        if class_weights is None:
            ce = F.cross_entropy(out.logits.float(), value, ignore_index=IGNORE, reduction="sum")
            per_level.append(ce / valid)
            continue
        w = torch.as_tensor([float(x) for x in class_weights], dtype=torch.float32, device=out.logits.device)
        if w.numel() != out.logits.shape[1]:
            raise LossInputError(f"{w.numel()} class weights for {out.logits.shape[1]} outputs per node")
        ce = F.cross_entropy(out.logits.float(), value, weight=w, ignore_index=IGNORE, reduction="sum")
        norm = w[value[value != IGNORE]].sum()
        per_level.append(ce / norm.clamp_min(1e-12))
    stacked = torch.stack(per_level)
    w = torch.tensor([float(x) for x in weights], dtype=stacked.dtype, device=stacked.device)
    return (stacked * w).sum(), stacked
