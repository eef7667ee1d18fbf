"""The quadtree decoder (a U-Net as in QGN): parameters, and the sparse forward.

Per level l, coarse to fine (Q5 .. Q0), the features of the active nodes are
    Q5:    relu(skip(E32))                                 every cell of the 1/32 map
    Q(l):  relu(up_bn(up(parent)) + skip(S_l))             the children of the active set above
then `blocks_per_level` residual blocks of two 3x3 submanifold convs, and a 1x1 head with
num_classes + 1 outputs (the last one is "mixed").  S_l is the encoder map at stride 2**l
(l = 4, 3, 2), or for l = 1, 0 a light stem on the image (a 4x4 stride-2 conv and a 3x3 conv)
evaluated only at the active sites.  `DecoderBase` holds the parameters; `SparseDecoder` here and
`train.dense.DenseDecoder` differ only in `forward`, so one state dict loads into both.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from train.config import ModelConfig
from train.resnet import SKIP_CHANNELS
from train.sparse import (ActiveSet, SparseIndexError, children_coords, children_transposed, gather_dense,
                          patch_conv, sparse_batch_norm, sparse_linear, subm_conv)

__all__ = ["DecoderBase", "SparseDecoder", "LevelOutput", "ConvBN", "ResBlock", "STEM_LEVELS", "target_coords",
           "all_cells"]

# Levels whose skip comes from the image stem (the encoder has no map at strides 2 and 1):
# level -> (kernel, stride, padding) of the stem conv on the image.
STEM_LEVELS = {1: (4, 2, 1), 0: (3, 1, 1)}


@dataclass
class LevelOutput:
    """One level of the output: coords (N, 3) int64 [b, row, col], logits (N, num_classes + 1)."""

    level: int
    coords: Tensor
    logits: Tensor


class ConvBN(nn.Module):
    """A bias-free k x k conv followed by batch norm, usable on a dense map or on active rows."""

    def __init__(self, cin: int, cout: int, k: int):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, padding=k // 2, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def dense(self, x: Tensor) -> Tensor:
        return self.bn(self.conv(x))

    def sparse(self, x: Tensor, active: ActiveSet) -> Tensor:
        return sparse_batch_norm(subm_conv(x, self.conv.weight, active), self.bn)


class ResBlock(nn.Module):
    """relu(x + bn(conv(relu(bn(conv(x)))))) with 3x3 (submanifold) convs."""

    def __init__(self, channels: int):
        super().__init__()
        self.a, self.b = ConvBN(channels, channels, 3), ConvBN(channels, channels, 3)

    def dense(self, x: Tensor) -> Tensor:
        return F.relu(x + self.b.dense(F.relu(self.a.dense(x))))

    def sparse(self, x: Tensor, active: ActiveSet) -> Tensor:
        return F.relu(x + self.b.sparse(F.relu(self.a.sparse(x, active)), active))


class StemConv(nn.Module):
    """conv(image) + bn + relu at one stride; `sparse` evaluates it only at the given sites."""

    def __init__(self, cout: int, k: int, stride: int, padding: int):
        super().__init__()
        self.conv = nn.Conv2d(3, cout, k, stride=stride, padding=padding, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def dense(self, image: Tensor) -> Tensor:
        return F.relu(self.bn(self.conv(image)))

    def sparse(self, image: Tensor, coords: Tensor) -> Tensor:
        y = patch_conv(image, coords, self.conv.weight, self.conv.stride[0], self.conv.padding[0])
        return F.relu(sparse_batch_norm(y, self.bn))


class DecoderLevel(nn.Module):
    """Parameters of one level: (up, up_bn) from the parent level, skip, residual blocks, head."""

    def __init__(self, cin_parent: int | None, channels: int, skip_channels: int, blocks: int, outputs: int):
        super().__init__()
        if cin_parent is not None:
            self.up = nn.ConvTranspose2d(cin_parent, channels, 2, stride=2, bias=False)
            self.up_bn = nn.BatchNorm2d(channels)
        self.skip = ConvBN(skip_channels, channels, 1)
        self.blocks = nn.ModuleList(ResBlock(channels) for _ in range(blocks))
        self.head = nn.Conv2d(channels, outputs, 1)


class DecoderBase(nn.Module):
    """Parameters shared by the sparse decoder and its dense twin (`levels.q5` .. `levels.q0`, `stem`)."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        enc = dict(zip((2, 3, 4, 5), SKIP_CHANNELS[cfg.encoder]))  # level -> encoder channels
        self.stem = nn.ModuleDict({f"s{l}": StemConv(cfg.stem_channels, *STEM_LEVELS[l]) for l in STEM_LEVELS})
        self.levels = nn.ModuleDict()
        parent = None
        for level, ch in zip(cfg.levels, cfg.decoder_channels):
            skip_ch = enc.get(level, cfg.stem_channels)
            self.levels[f"q{level}"] = DecoderLevel(parent, ch, skip_ch, cfg.blocks_per_level, cfg.num_classes + 1)
            parent = ch

    @property
    def mixed(self) -> int:
        """Index of the "mixed" output (= num_classes)."""
        return self.cfg.num_classes


class SparseDecoder(DecoderBase):
    """forward(feats {stride: (B, C, H/s, W/s)}, image (B, 3, H, W), targets or None) -> [LevelOutput].

    With targets (a LevelTarget per level, coarse to fine) the active set of each level is exactly
    the targets' coords (teacher forcing); without, Q5 is every cell and each finer level holds the
    children of the nodes whose argmax is "mixed", so a decided cell never comes back.
    """

    def forward(self, feats: dict[int, Tensor], image: Tensor, targets: list | None = None) -> list[LevelOutput]:
        batch, _, height, width = image.shape
        outputs: list[LevelOutput] = []
        parent: tuple[ActiveSet, Tensor] | None = None
        for i, level in enumerate(self.cfg.levels):
            grid = (height >> level, width >> level)
            if targets is not None:
                coords = target_coords(targets, i, level, image.device)
            elif parent is None:
                coords = all_cells(batch, grid, image.device)
            else:
                split = outputs[-1].logits.argmax(1) == self.mixed
                coords = children_coords(outputs[-1].coords, split, grid)
            active = ActiveSet(coords, batch, grid, level)
            x = self._level_features(level, active, parent, feats, image)
            mod = self.levels[f"q{level}"]
            for block in mod.blocks:
                x = block.sparse(x, active)
            outputs.append(LevelOutput(level, coords, sparse_linear(x, mod.head.weight, mod.head.bias)))
            parent = (active, x)
        return outputs

    def _level_features(self, level: int, active: ActiveSet, parent: tuple[ActiveSet, Tensor] | None,
                        feats: dict[int, Tensor], image: Tensor) -> Tensor:
        """(N, C_l) features of the level's active sites before its residual blocks."""
        mod, coords = self.levels[f"q{level}"], active.coords
        if level in STEM_LEVELS:
            skip_in = self.stem[f"s{level}"].sparse(image, coords)
        else:
            skip_in = gather_dense(feats[1 << level], coords)
        skip = mod.skip.sparse(skip_in, active)
        if parent is None:
            return F.relu(skip)
        parent_set, parent_x = parent
        parent_coords = torch.stack([coords[:, 0], coords[:, 1] >> 1, coords[:, 2] >> 1], 1)
        parent_row = parent_set.lookup(parent_coords)
        if parent_row.numel() and parent_row.min() < 0:
            raise SparseIndexError(f"level {level}: a node whose parent is not active at level {level + 1}")
        pos = 2 * (coords[:, 1] & 1) + (coords[:, 2] & 1)
        up = sparse_batch_norm(children_transposed(parent_x, parent_row, pos, mod.up.weight), mod.up_bn)
        return F.relu(up + skip)


def target_coords(targets: list, i: int, level: int, device: torch.device) -> Tensor:
    """(N, 3) int64 coords of targets[i], which must be level `level` (the teacher's active set)."""
    if len(targets) <= i or int(targets[i].level) != level:
        got = [int(t.level) for t in targets]
        raise SparseIndexError(f"targets: expected levels coarse to fine ending at 0, got {got}")
    return targets[i].coords.to(device=device, dtype=torch.long)


def all_cells(batch: int, grid: tuple[int, int], device: torch.device) -> Tensor:
    """(B * H * W, 3) [b, row, col] of every cell, row-major per batch item."""
    b, r, c = torch.meshgrid(torch.arange(batch, device=device), torch.arange(grid[0], device=device),
                             torch.arange(grid[1], device=device), indexing="ij")
    return torch.stack([b.reshape(-1), r.reshape(-1), c.reshape(-1)], 1)
