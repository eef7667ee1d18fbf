"""The frozen configuration that rebuilds a StereoNet model (stored inside every checkpoint)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, fields
from typing import Any

from stereonet.errors import StereoConfigError

__all__ = ["StereoNetConfig", "StereoConfigError"]


@dataclass(frozen=True)
class StereoNetConfig:
    """Architecture of the StereoNet-style network (Khamis et al., ECCV 2018).

    max_disparity: disparity range at full resolution, px (a multiple of 2**downsample).
    downsample: number of stride-2 convolutions in the feature tower (3 -> cost volume at 1/8).
    feature_channels: width of the feature tower and of the cost volume's feature differences.
    tower_blocks: residual blocks at the coarsest scale of the tower.
    cost_channels, cost_layers: width and depth of the 3D convolutions that filter the cost volume
        (24 rather than 16 channels: oneDNN's CPU Conv3d kernels are several times slower below 24).
    refine_channels: one entry per refinement stage, coarse to fine (1/4, 1/2, 1/1 for downsample=3);
        each stage upsamples the disparity x2 and adds a residual predicted from it and the left image.
    refine_dilations: dilations of the residual blocks of each refinement stage.
    refine_with_error: also feed each refinement stage |left - right warped by the upsampled
        disparity| (a departure from StereoNet, whose refinement sees only colour): a re-matching cue
        that lets the residual fix sub-candidate errors, not only align edges.
    """

    max_disparity: int = field(default=192, metadata={
        "help": "Disparity range of the network, px at full resolution (multiple of 8)."})
    downsample: int = 3
    feature_channels: int = 32
    tower_blocks: int = 3
    cost_channels: int = 24
    cost_layers: int = 3
    refine_channels: tuple[int, ...] = (32, 16, 8)
    refine_dilations: tuple[int, ...] = (1, 2, 4, 8, 1)
    refine_with_error: bool = True

    def __post_init__(self) -> None:
        if not 1 <= self.downsample <= 4:
            raise StereoConfigError(f"downsample must be in 1..4, got {self.downsample}")
        if self.max_disparity <= 0 or self.max_disparity % self.factor:
            raise StereoConfigError(
                f"max_disparity must be a positive multiple of {self.factor}, got {self.max_disparity}"
            )
        for name in ("feature_channels", "cost_channels", "cost_layers"):
            if getattr(self, name) <= 0:
                raise StereoConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if self.tower_blocks < 0:
            raise StereoConfigError(f"tower_blocks must be >= 0, got {self.tower_blocks}")
        if len(self.refine_channels) != self.downsample or min(self.refine_channels) <= 0:
            raise StereoConfigError(
                f"refine_channels needs {self.downsample} positive entries (one per x2 stage), "
                f"got {self.refine_channels}"
            )
        if not self.refine_dilations or min(self.refine_dilations) <= 0:
            raise StereoConfigError(f"refine_dilations must be positive, got {self.refine_dilations}")

    @property
    def factor(self) -> int:
        """Resolution ratio of the cost volume: 2**downsample."""
        return 2**self.downsample

    @property
    def num_candidates(self) -> int:
        """Disparity candidates in the cost volume (at the coarse scale)."""
        return self.max_disparity // self.factor

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "StereoNetConfig":
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise StereoConfigError(f"unknown StereoNetConfig keys {sorted(unknown)}")
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})
