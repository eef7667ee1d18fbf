"""A conventional dense baseline (`model.arch=dense-lite`): the same ResNet encoder, a light FPN head.

What a user picking a fast obstacle segmenter would otherwise train (the semantic-FPN recipe that
most efficient segmentation networks follow), so the quadtree network has an honest rival:

    lateral 1x1 conv + BN on the encoder maps at strides 32, 16, 8, 4  -> LITE_CHANNELS each
    top-down: nearest x2 upsampling of the coarser sum, added to the lateral
    stride 8: one 3x3 conv + BN + ReLU on the merged map (LITE_CHANNELS)
    stride 4: one 3x3 conv + BN + ReLU (LITE_CHANNELS -> LITE_HEAD_CHANNELS), a 1x1 head to num_classes
    logits bilinearly upsampled x4 to the input size

It predicts every pixel directly: there is no quadtree and no "mixed" output, it is trained with
plain cross-entropy on the shard's dense `/label` (255 ignored), and Table III (the share of the
image decided per quadtree level) does not apply to it.  The decoder's widths are fixed constants,
not ModelConfig fields, so older checkpoints and their config hashes stay valid.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from labels.classes import IGNORE
from train.resnet import ENCODER_BUILDERS, IMAGENET_MEAN, IMAGENET_STD, SKIP_CHANNELS

__all__ = ["DenseLiteNet", "DenseOutput", "dense_lite_loss", "LITE_CHANNELS", "LITE_HEAD_CHANNELS", "IGNORE"]

LITE_CHANNELS = 128
LITE_HEAD_CHANNELS = 64
STRIDES = (32, 16, 8, 4)  # coarse to fine, the encoder maps the head reads


@dataclass
class DenseOutput:
    """logits (B, num_classes, H, W) float at the input resolution; batch_size and image_size (H, W)."""

    logits: Tensor
    batch_size: int
    image_size: tuple[int, int]

    def label_map(self) -> Tensor:
        """(B, H, W) uint8 argmax class map (0..num_classes-1)."""
        return self.logits.argmax(1).to(torch.uint8)


def _conv_bn(cin: int, cout: int, k: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=k // 2, bias=False), nn.BatchNorm2d(cout))


class LiteHead(nn.Module):
    """forward(feats {stride: (B, C_s, H/s, W/s)}) -> (B, num_classes, H/4, W/4) logits."""

    def __init__(self, encoder: str, num_classes: int):
        super().__init__()
        enc = dict(zip((4, 8, 16, 32), SKIP_CHANNELS[encoder]))
        self.lateral = nn.ModuleDict({f"s{s}": _conv_bn(enc[s], LITE_CHANNELS, 1) for s in STRIDES})
        self.smooth8 = _conv_bn(LITE_CHANNELS, LITE_CHANNELS, 3)
        self.smooth4 = _conv_bn(LITE_CHANNELS, LITE_HEAD_CHANNELS, 3)
        self.head = nn.Conv2d(LITE_HEAD_CHANNELS, num_classes, 1)

    def forward(self, feats: dict[int, Tensor]) -> Tensor:
        x = None
        for s in STRIDES:
            lat = self.lateral[f"s{s}"](feats[s])
            x = lat if x is None else lat + F.interpolate(x, scale_factor=2, mode="nearest")
            if s == 8:
                x = F.relu(self.smooth8(x))
        return self.head(F.relu(self.smooth4(x)))


class DenseLiteNet(nn.Module):
    """encoder (torchvision ResNet names, as in QuadtreeNet) + `LiteHead` under `decoder`.

    forward(images (B, 3, H, W) float RGB in [0, 1], targets=None) -> DenseOutput.  `targets` (the
    quadtree) is accepted so that trainer and evaluator call every arch alike, and ignored.  H and W
    must be multiples of 32 (the top-down sums need the encoder maps to halve exactly); ValueError if not.
    """

    def __init__(self, cfg):
        super().__init__()
        self.cfg = cfg
        self.encoder = ENCODER_BUILDERS[cfg.encoder]()
        self.decoder = LiteHead(cfg.encoder, cfg.num_classes)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, images: Tensor, targets: list | None = None) -> DenseOutput:
        if images.dim() != 4 or images.shape[1] != 3 or images.shape[2] % 32 or images.shape[3] % 32:
            raise ValueError(f"images must be (B, 3, H, W) with H, W multiples of 32, got {tuple(images.shape)}")
        x = (images - self.mean) / self.std
        logits = self.decoder(self.encoder(x))
        size = (int(images.shape[2]), int(images.shape[3]))
        logits = F.interpolate(logits, size=size, mode="bilinear", align_corners=False)
        return DenseOutput(logits, int(images.shape[0]), size)


def dense_lite_loss(output: DenseOutput, labels: Tensor, class_weights=None) -> tuple[Tensor, Tensor]:
    """(total scalar, per_level (0,)) : mean cross-entropy over valid pixels of labels (B, H, W), 255 ignored.

    class_weights: None, or one weight per class (then the weighted mean; extra entries, such as the
    quadtree's "mixed" weight, are dropped).

    per_level is empty (no quadtree levels) so the trainer's per-level log columns stay absent.
    A batch with no valid pixel gives 0 with the graph kept connected.
    """
    labels = labels.to(device=output.logits.device, dtype=torch.long)
    logits = output.logits.float()
    if not bool((labels != IGNORE).any()):
        total = logits.sum() * 0.0
    else:
        weight = None if class_weights is None else torch.as_tensor(
            [float(x) for x in class_weights][:logits.shape[1]], dtype=torch.float32, device=logits.device)
        total = F.cross_entropy(logits, labels, weight=weight, ignore_index=IGNORE)
    return total, logits.new_zeros(0)
