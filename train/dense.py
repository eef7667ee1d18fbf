"""The dense twin of the quadtree decoder: the same parameters, every cell of every level computed.

This is the paper's dense counterpart.  Each level runs its blocks on the full grid with ordinary
convolutions (zero padding); the outputs are then read at the same active sets the sparse decoder
would use (the targets' in training, the argmax-driven ones at inference), so loss, painting and
evaluation are shared.  With every node active the two decoders compute the same numbers.
"""

from __future__ import annotations

import torch.nn.functional as F
from torch import Tensor

from train.decoder import STEM_LEVELS, DecoderBase, LevelOutput, all_cells, target_coords
from train.sparse import children_coords, gather_dense

__all__ = ["DenseDecoder"]


class DenseDecoder(DecoderBase):
    """forward(feats {stride: map}, image (B, 3, H, W), targets or None) -> [LevelOutput]; see SparseDecoder."""

    def forward(self, feats: dict[int, Tensor], image: Tensor, targets: list | None = None) -> list[LevelOutput]:
        maps = self.dense_logits(feats, image)
        batch, _, height, width = image.shape
        outputs: list[LevelOutput] = []
        for i, (level, logit_map) in enumerate(zip(self.cfg.levels, maps)):
            grid = (height >> level, width >> level)
            if targets is not None:
                coords = target_coords(targets, i, level, image.device)
            elif i == 0:
                coords = all_cells(batch, grid, image.device)
            else:
                split = outputs[-1].logits.argmax(1) == self.mixed
                coords = children_coords(outputs[-1].coords, split, grid)
            outputs.append(LevelOutput(level, coords, gather_dense(logit_map, coords)))
        return outputs

    def dense_logits(self, feats: dict[int, Tensor], image: Tensor) -> list[Tensor]:
        """Logit maps (B, num_classes + 1, H >> l, W >> l) of every level, coarse to fine."""
        maps, x = [], None
        for level in self.cfg.levels:
            mod = self.levels[f"q{level}"]
            if level in STEM_LEVELS:
                skip_in = self.stem[f"s{level}"].dense(image)
            else:
                skip_in = feats[1 << level]
            skip = mod.skip.dense(skip_in)
            x = F.relu(skip) if x is None else F.relu(mod.up_bn(mod.up(x)) + skip)
            for block in mod.blocks:
                x = block.dense(x)
            maps.append(mod.head(x))
        return maps
