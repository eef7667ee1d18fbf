"""benchmarks/bench_confidence.py's fit: the grid weights that rank frames by D1-all, the network terms a backend lacks left out."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stereonet.confidence import TERMS, ConfidenceConfig

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_confidence import check, fit  # noqa: E402


def _rows() -> pd.DataFrame:
    """Two backends over 8 frames: `agreement` (fused only) and `sgbm_density` order the frames
    exactly by D1-all, the other terms are noise; the sgbm backend has no agreement term (NaN), the
    fused one no fill_consistency (NaN)."""
    rng = np.random.default_rng(0)
    d1 = np.linspace(0.05, 0.6, 8)
    rows = []
    for backend in ("fused", "sgbm"):
        for i, d in enumerate(d1):
            row = {"frame": f"f{i}", "copy": "untouched" if i < 3 else "dark", "backend": backend, "d1_all": d,
                   **{t: rng.uniform(0.2, 1.0) for t in TERMS}}
            row["sgbm_density"] = 1.0 - d
            row["agreement"] = 1.0 - d if backend == "fused" else np.nan
            row["net_lr"] = rng.uniform(0.2, 1.0) if backend == "fused" else np.nan
            row["fill_consistency"] = rng.uniform(0.2, 1.0) if backend == "sgbm" else np.nan
            rows.append(row)
    return pd.DataFrame(rows)


def test_fit_finds_the_terms_that_rank_the_frames_and_a_threshold_between():
    rows = _rows()
    no_fill = ConfidenceConfig(weights=(0.5, 0.0, 2.0, 0.0, 2.0, 2.0, 0.0, 0.0))
    cfg, threshold = fit(rows, no_fill)
    w = dict(zip(TERMS, cfg.weights))
    assert w["sgbm_density"] > 0 and w["agreement"] + w["sgbm_density"] > 0
    assert all(w[t] == 0 for t in ("exposure", "texture", "photometric", "net_lr"))  # noise terms unused
    res = check(rows, cfg, threshold)
    for backend in ("fused", "sgbm"):
        assert res[backend]["spearman"] == pytest.approx(1.0)
        assert res[backend]["untouched_kept"] == 3 and res[backend]["bad_dropped"] == res[backend]["bad"] > 0
    # A weighting on noise ranks worse.
    noisy = ConfidenceConfig(weights=(2.0, 2.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0))
    assert check(rows, noisy, 0.0)["fused"]["spearman"] < 0.9


def test_fit_keeps_the_row_fill_and_sharpness_weights_it_is_given():
    """fill_consistency (sgbm's alone) is chosen by benchmarks/fit_fill_consistency.py and sharpness by
    benchmarks/fit_sharpness.py, not by this grid: the fit keeps base's weights for them, and the noise
    they are here costs sgbm its exact ranking."""
    rows = _rows()
    cfg, _ = fit(rows, ConfidenceConfig())
    w = dict(zip(TERMS, cfg.weights))
    assert w["fill_consistency"] == ConfidenceConfig().weights[TERMS.index("fill_consistency")] > 0
    assert w["sharpness"] == ConfidenceConfig().weights[TERMS.index("sharpness")] > 0
    assert w["sgbm_density"] > 0
    res = check(rows, cfg, 0.0)
    assert res["sgbm"]["spearman"] < 1.0  # with the noise held in, sgbm ranks worse than the exact 1 without it
