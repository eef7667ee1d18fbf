"""benchmarks/fit_fill_consistency.py's grid point score: the synthetic ranking and the GT-free rules on real frames."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from fit_fill_consistency import score  # noqa: E402


def _synthetic() -> pd.DataFrame:
    """Two scenes, each untouched and 4 copies: the fill's jumps alone order them by D1-all (exposure and
    density are flat), the worst copy of each over 40 %."""
    rows = []
    for scene in ("a", "b"):
        for i, (tag, d1) in enumerate([("untouched", 0.1), ("blur-2", 0.15), ("blur-5", 0.2), ("noise-12", 0.3),
                                       ("noise-35", 0.6)]):
            rows.append({"frame": scene, "copy": tag, "d1_all": d1 + (0.01 if scene == "b" else 0.0),
                         "fill_jump_share": 0.002 + 0.02 * i + (0.001 if scene == "b" else 0.0),
                         "exposure": 1.0, "sgbm_density": 0.6})
    return pd.DataFrame(rows)


def _unlabelled(copy_jumps: float) -> pd.DataFrame:
    """One real frame without GT and its copy at the stronger blur level, whose fill jumps `copy_jumps`."""
    base = {"d1_all": np.nan, "exposure": 0.9, "sgbm_density": 0.55}
    return pd.DataFrame([{"frame": "r", "copy": "untouched", "fill_jump_share": 0.02, **base},
                         {"frame": "r", "copy": "blur-5", "fill_jump_share": copy_jumps, **base}])


def test_score_ranks_the_synthetic_frames_and_keeps_the_rules():
    good = score(_synthetic(), _unlabelled(0.03), 0.1, 8.0, threshold=0.59, margin=0.03)
    assert good["spearman"] == pytest.approx(1.0)  # the fill jumps break the density's ties in D1 order
    assert good["stronger_copies_below"] == "1/1" and good["lowest_unlabelled"] >= 0.62
    assert good["lowest_untouched"] >= 0.62 and good["highest_bad"] <= 0.56 and good["kept"]
    with np.errstate(invalid="ignore", divide="ignore"):  # every frame alike: no rank correlation (NaN)
        without = score(_synthetic(), _unlabelled(0.03), 0.1, 0.0, threshold=0.59, margin=0.03)
    assert not without["spearman"] >= 0.5  # flat exposure and density alone cannot rank them
    # A degraded copy of the real frame whose fill jumps less than the frame's own: the rule fails.
    assert not score(_synthetic(), _unlabelled(0.01), 0.1, 8.0, threshold=0.59, margin=0.03)["kept"]
    # A real untouched frame too close to the threshold (the synthetic ones clear it): the rule fails.
    high = score(_synthetic(), _unlabelled(0.03), 0.1, 8.0, threshold=0.75, margin=0.03)
    assert high["lowest_untouched"] >= 0.78 and high["lowest_unlabelled"] < 0.78 and not high["kept"]
