"""The stereo network that ships with qseg: the default `--checkpoint` of `--depth stereonet|fused`.

Built by `make stereonet-ship` (synthetic scenes, then the 20 real KITTI odometry pairs of
../shared/realdata without labels; docs/BENCHMARKS.md ("Stereo depth") gives its provenance and its
scores on the real GT frames).  `make labels` adapts it to the user's own root (ADAPT_STEPS) first.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["SHIPPED_STEREONET", "default_checkpoint"]

SHIPPED_STEREONET = Path(__file__).resolve().parents[1] / "weights" / "stereonet-kitti.pt"


def default_checkpoint(checkpoint: str | Path | None) -> str | Path:
    """`checkpoint`, or the shipped network when none is given."""
    return SHIPPED_STEREONET if checkpoint is None else checkpoint
