"""benchmarks/fit_sharpness.py's grid point score: the sharpness term ranks blurred frames by their D1-all."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from fit_sharpness import score  # noqa: E402


def _rows() -> pd.DataFrame:
    """One backend, six frames: the shared terms are flat, only the image ratio tells the blurred ones
    (the worse D1-all) apart; the two sharp ones sit above every reference of the grid."""
    rows = []
    for i, (ratio, d1) in enumerate([(0.7, 0.05), (0.65, 0.06), (0.35, 0.12), (0.3, 0.15), (0.25, 0.2), (0.2, 0.3)]):
        rows.append({"frame": f"f{i}", "copy": "untouched", "backend": "fused", "d1_all": d1, "ratio": ratio,
                     "exposure": 0.9, "sgbm_density": 0.6, "agreement": 0.9, "net_lr": 0.7, "texture": 0.3,
                     "photometric": 0.8})
    return pd.DataFrame(rows)


def test_score_rewards_the_term_when_blur_is_what_ranks_the_frames():
    rows = _rows()
    assert score(rows, 0.5, 1.0)["fused"] > 0.98  # the ratio orders the frames (the two sharp ones tie at the cap)
    with np.errstate(invalid="ignore", divide="ignore"):  # every frame alike: no rank correlation (NaN)
        assert not score(rows, 0.5, 0.0)["fused"] > 0.5  # without it every frame scores alike: no ranking
        # A reference under every ratio caps them all at 1: the term can no longer tell the frames apart.
        assert not score(rows, 0.1, 1.0)["fused"] > 0.5
