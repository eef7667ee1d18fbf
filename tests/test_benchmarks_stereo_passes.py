"""benchmarks/stereo_passes.py: the benchmarks' recomputation of each backend from cached passes is the backend's own run."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from pipeline.depth.backends import make_backend
from pipeline.depth.checkpoint import save_checkpoint
from stereonet.confidence import ConfidenceConfig
from stereonet.evaluate import fill_invalid
from stereonet.model import build_model

from _stereonet_helpers import make_frame, small_config

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from stereo_passes import from_passes, passes  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("weights", [None, (0.5, 0.5, 2.0, 2.0, 1.0, 1.0, 0.0, 1.0)], ids=["default", "net_lr"])
def test_from_passes_gives_each_backends_own_disparity_and_confidence(tmp_path, weights):
    ckpt = tmp_path / "net.pt"
    save_checkpoint(ckpt, build_model(small_config()), step=0)
    frame = make_frame(96, 256, seed=4, d_far=6, d_near=20, boxes=2)
    conf = ConfidenceConfig(weights=weights) if weights else ConfidenceConfig()
    net = make_backend("stereonet", ckpt, "cpu", confidence=conf)
    p = passes(net, frame, tmp_path / "cache")
    assert (tmp_path / "cache").rglob("*.npz")
    again = passes(net, frame, tmp_path / "cache")  # read back from the cache
    assert all(np.array_equal(p[k], again[k]) for k in p)
    for name in ("sgbm", "stereonet", "fused"):
        result = make_backend(name, ckpt, "cpu", confidence=conf)(frame)
        disparity, confidence = from_passes(name, frame, p, confidence=conf)
        np.testing.assert_allclose(disparity, fill_invalid(result.disparity, result.valid), atol=1e-5, err_msg=name)
        assert confidence == result.confidence, name
    sgbm_terms = from_passes("sgbm", frame, p)[1]["terms"]
    assert "agreement" not in sgbm_terms and "fill_consistency" in sgbm_terms  # no network; its own row fill
    assert "fill_consistency" not in from_passes("fused", frame, p)[1]["terms"]
    with pytest.raises(ValueError, match="unknown backend"):
        from_passes("gt", frame, p)
