"""Synthetic scenes for the benchmarks: a root rendered once by `qseg-pipeline synth`, then reused.

    from synth_frames import synthetic_manifest
    man = synthetic_manifest(Path("runs/heldout"), frames=20, size="640x192", seed=1000, layout="raw")
"""

from __future__ import annotations

from pathlib import Path

from click.testing import CliRunner

from pipeline.cli import main as cli
from pipeline.inputs.manifest import Manifest, manifest_or_root

__all__ = ["synthetic_manifest", "FUSION_SYNTH_ROOT"]

# The 12 KITTI-sized synthetic scenes (seed 2020) on which fusion and confidence choices are made
# without the real GT frames (calibrate_fusion.py, bench_fusion.py, fusion_errors.py, fit_fill_consistency.py).
FUSION_SYNTH_ROOT = Path(__file__).resolve().parents[1] / "runs" / "fusion-synth"


def synthetic_manifest(root: Path, frames: int, size: str, seed: int, layout: str) -> Manifest:
    """The manifest of `root`, rendering it first (FRAMES scenes of SIZE, SEED, LAYOUT) if it is missing."""
    if not root.exists():
        res = CliRunner().invoke(cli, ["synth", str(root), "--frames", str(frames), "--size", size,
                                       "--seed", str(seed), "--layout", layout])
        if res.exit_code:
            raise SystemExit(f"synth failed: {res.output}")
    return manifest_or_root(root)
