"""Paint a dense label map from the predicted quadtree."""

from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["paint", "UNPAINTED"]

UNPAINTED = 255


def paint(output, batch_size: int, height: int, width: int) -> Tensor:
    """(B, H, W) uint8 class map (0..num_classes-1) painted from a QuadtreeOutput.

    Every node paints its 2**l x 2**l cell with its best *class* (argmax over the class outputs,
    "mixed" excluded), coarse to fine, finer levels overwriting: a leaf's colour is its argmax, and a
    "mixed" node whose children are missing (e.g. at Q0, or a teacher-forced output) still gets its
    most likely class instead of a hole.  Pixels no node covers stay 255.
    """
    canvas = None
    for lvl in output:
        scale = 1 << lvl.level
        grid_h, grid_w = height // scale, width // scale
        cells = torch.full((batch_size, grid_h, grid_w), UNPAINTED, dtype=torch.uint8, device=lvl.logits.device)
        if lvl.coords.numel():
            num_classes = lvl.logits.shape[1] - 1
            cls = lvl.logits[:, :num_classes].argmax(1).to(torch.uint8)
            cells[lvl.coords[:, 0], lvl.coords[:, 1], lvl.coords[:, 2]] = cls
        full = cells.repeat_interleave(scale, 1).repeat_interleave(scale, 2)
        canvas = full if canvas is None else torch.where(full != UNPAINTED, full, canvas)
    if canvas is None:
        return torch.full((batch_size, height, width), UNPAINTED, dtype=torch.uint8)
    return canvas
