"""The quadtree segmentation network: ResNet encoder + quadtree decoder (sparse or its dense twin).

    model = build_model(ModelConfig(arch="sparse", encoder="resnet18"))
    out = model(images, targets)          # training: teacher forcing on the targets' active sets
    out = model(images)                   # inference: active sets from the argmax ("mixed" splits)
    out.levels[0].coords, out.levels[0].logits   # Q5: (N, 3) [b, row, col], (N, 5)
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from labels.quadtree import quadtree_cell
from train.config import ModelConfig
from train.decoder import LevelOutput, SparseDecoder
from train.dense import DenseDecoder
from train.dense_lite import DenseLiteNet
from train.errors import TrainError
from train.resnet import ENCODER_BUILDERS, IMAGENET_MEAN, IMAGENET_STD

__all__ = ["QuadtreeNet", "QuadtreeOutput", "LevelOutput", "build_model", "IMAGENET_MEAN", "IMAGENET_STD",
           "ModelInputError"]

DECODERS = {"sparse": SparseDecoder, "dense": DenseDecoder}


class ModelInputError(TrainError, ValueError):
    """Images or targets the network cannot take (shape, size, level order)."""


@dataclass
class QuadtreeOutput:
    """Per level, coarse to fine (Q5 first): `levels[i].coords (N, 3) int64 [b, row, col]` and
    `levels[i].logits (N, num_classes + 1) float` (the last column is "mixed").
    batch_size and image_size (H, W) are those of the input."""

    levels: list[LevelOutput]
    batch_size: int
    image_size: tuple[int, int]

    def __iter__(self):
        return iter(self.levels)

    def __len__(self) -> int:
        return len(self.levels)

    def __getitem__(self, i: int) -> LevelOutput:
        return self.levels[i]


class QuadtreeNet(nn.Module):
    """encoder (torchvision ResNet names) + decoder (`levels.q5`..`levels.q0`, `stem`).

    forward(images (B, 3, H, W) float RGB in [0, 1], targets: list[LevelTarget] | None) -> QuadtreeOutput.
    H and W must be multiples of 32.  ImageNet normalisation happens inside (torchvision weights
    expect it), with constant buffers that are not part of the state dict.
    """

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = ENCODER_BUILDERS[cfg.encoder]()
        self.decoder = DECODERS[cfg.arch](cfg)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: Tensor, targets: list | None = None) -> QuadtreeOutput:
        self._check(images, targets)
        x = (images - self.mean) / self.std
        levels = self.decoder(self.encoder(x), x, targets)
        return QuadtreeOutput(levels, int(images.shape[0]), (int(images.shape[2]), int(images.shape[3])))

    def _check(self, images: Tensor, targets: list | None) -> None:
        cell = quadtree_cell(self.cfg.num_levels)
        if images.dim() != 4 or images.shape[1] != 3 or not images.is_floating_point():
            raise ModelInputError(f"images must be float (B, 3, H, W), got {images.dtype} {tuple(images.shape)}")
        if images.shape[2] % cell or images.shape[3] % cell:
            raise ModelInputError(f"image size {tuple(images.shape[2:])} (H, W): both must be multiples of {cell}")
        if targets is not None and [int(t.level) for t in targets] != list(self.cfg.levels):
            raise ModelInputError(f"targets: levels {[int(t.level) for t in targets]}, expected {list(self.cfg.levels)}")


def build_model(cfg: ModelConfig) -> QuadtreeNet | DenseLiteNet:
    """The network for `cfg`: sparse or dense quadtree decoder (same parameter names either way), or
    the conventional dense baseline `train.dense_lite.DenseLiteNet` for arch "dense-lite"."""
    if cfg.arch == "dense-lite":
        return DenseLiteNet(cfg)
    return QuadtreeNet(cfg)
