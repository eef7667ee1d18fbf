"""The model's configuration: one frozen dataclass, validated at construction, stored in checkpoints."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from train.errors import TrainConfigError

__all__ = ["ModelConfig", "ARCHS", "ENCODERS", "TrainConfigError"]

ARCHS = ("sparse", "dense", "dense-lite")
ENCODERS = ("resnet18", "resnet50")
# Q5 is decoded on the encoder's 1/32 map, so the level count is fixed by the encoder's depth.
SUPPORTED_LEVELS = 6
# Bounds of the size-like fields: the decoder's weights grow with channels squared (8192 channels
# of a 3x3 sparse conv: 2.4 GiB per block).
MAX_CHANNELS = 8192
MAX_BLOCKS_PER_LEVEL = 64


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of the quadtree segmentation network.

    arch: "sparse" (decoder runs on the active quadtree nodes only) or "dense" (every cell of every
        level; the paper's dense counterpart, same parameter names), or "dense-lite" (a conventional
        FPN head to stride 4 with bilinear logits, no quadtree: train.dense_lite; the decoder_*,
        blocks_per_level, stem_channels and level_weights fields do not apply to it).
    encoder: "resnet18" | "resnet50" (torchvision layout, so torchvision weights load).
    num_classes: leaf classes (0 ground, 1 close, 2 middle, 3 far); the heads add one "mixed" output.
    num_levels: quadtree levels Q5..Q0 (only 6: Q5 is the encoder's 1/32 map).
    decoder_channels: feature channels per level, coarse to fine (Q5 first).
    blocks_per_level: submanifold residual blocks per level.
    stem_channels: channels of the light image stem that feeds the skips of Q1 (1/2) and Q0 (1/1).
    level_weights: lambda_l of the paper's Eq. 4, coarse to fine.
    encoder_weights: a local torchvision ResNet state-dict file (resnet18-*.pth / resnet50-*.pth, as
        torchvision saves it) the encoder starts from when training ("" = random initialisation;
        nothing is ever downloaded).  Read by `qseg-train fit` only (train.resnet.load_encoder_weights);
        a checkpoint carries the trained weights, so evaluating one never opens this file.
    """

    arch: str = "sparse"
    encoder: str = "resnet18"
    num_classes: int = 4
    num_levels: int = 6
    decoder_channels: tuple[int, ...] = (512, 256, 128, 64, 64, 64)
    blocks_per_level: int = 1
    stem_channels: int = 32
    level_weights: tuple[float, ...] = field(default=(1.0, 1.0, 1.0, 1.0, 1.0, 1.0))
    encoder_weights: str = ""

    def __post_init__(self) -> None:
        # Lists arrive from JSON; store tuples so the config stays hashable and immutable.
        object.__setattr__(self, "decoder_channels", tuple(int(c) for c in self.decoder_channels))
        object.__setattr__(self, "level_weights", tuple(float(w) for w in self.level_weights))
        if self.arch not in ARCHS:
            raise TrainConfigError(f"model.arch={self.arch!r}: expected one of {ARCHS}")
        if self.encoder not in ENCODERS:
            raise TrainConfigError(f"model.encoder={self.encoder!r}: expected one of {ENCODERS}")
        if not 1 <= self.num_classes <= 255:  # uint8 class ids, 255 = ignore
            raise TrainConfigError(f"model.num_classes={self.num_classes}: must be within 1..255")
        if self.num_levels != SUPPORTED_LEVELS:
            raise TrainConfigError(
                f"model.num_levels={self.num_levels}: only {SUPPORTED_LEVELS} is supported "
                "(Q5 is decoded on the encoder's 1/32 map)")
        if len(self.decoder_channels) != self.num_levels or min(self.decoder_channels) < 1 \
                or max(self.decoder_channels) > MAX_CHANNELS:
            raise TrainConfigError(f"model.decoder_channels={list(self.decoder_channels)}: need "
                              f"{self.num_levels} values within 1..{MAX_CHANNELS}, coarse to fine")
        if len(self.level_weights) != self.num_levels or min(self.level_weights) < 0:
            raise TrainConfigError(f"model.level_weights={list(self.level_weights)}: need "
                              f"{self.num_levels} non-negative values, coarse to fine")
        if not 0 <= self.blocks_per_level <= MAX_BLOCKS_PER_LEVEL:
            raise TrainConfigError(f"model.blocks_per_level={self.blocks_per_level}: must be within "
                                   f"0..{MAX_BLOCKS_PER_LEVEL}")
        if not isinstance(self.encoder_weights, str):
            raise TrainConfigError(f"model.encoder_weights={self.encoder_weights!r}: must be a file path (text)")
        if not 1 <= self.stem_channels <= MAX_CHANNELS:
            raise TrainConfigError(f"model.stem_channels={self.stem_channels}: must be within 1..{MAX_CHANNELS}")

    @property
    def levels(self) -> tuple[int, ...]:
        """Level ids coarse to fine, e.g. (5, 4, 3, 2, 1, 0)."""
        return tuple(range(self.num_levels - 1, -1, -1))

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict (tuples as lists); `ModelConfig.from_dict` rebuilds the same config."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> "ModelConfig":
        """Inverse of `to_dict`; an unknown key raises TrainConfigError naming it."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise TrainConfigError(f"model config: unknown key(s) {unknown}; known: {sorted(known)}")
        return cls(**data)
