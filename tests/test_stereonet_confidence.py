"""The per-frame depth confidence without GT (stereonet.confidence): the pure combination and its terms."""

from __future__ import annotations

import numpy as np
import pytest

from stereonet.confidence import TERMS, ConfidenceConfig, confidence_terms, frame_confidence, zncc_at_disparity
from stereonet.errors import BackendError


def _pair(shift: int = 4, size: tuple[int, int] = (40, 80), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A textured grey pair whose true disparity is `shift` px everywhere: right(x) = left(x + shift)."""
    rng = np.random.default_rng(seed)
    h, w = size
    wide = rng.integers(30, 220, (h, w + shift)).astype(np.uint8)
    return wide[:, :w].copy(), wide[:, shift:shift + w].copy()


def test_frame_confidence_is_the_weighted_geometric_mean_of_clipped_terms():
    cfg = ConfidenceConfig(weights=(1.0, 0.0, 2.0, 0.5))
    terms = {"exposure": 0.9, "sgbm_density": 0.5, "photometric": 0.64}  # texture: weight 0, may be missing
    assert frame_confidence(terms, cfg) == pytest.approx((0.9 * 0.25 * 0.8) ** (1 / 3.5))
    assert frame_confidence({**terms, "exposure": 1.7}, cfg) == pytest.approx((0.25 * 0.8) ** (1 / 3.5))  # clipped
    assert frame_confidence({"exposure": 0.7, "texture": 0.7, "sgbm_density": 0.7, "photometric": 0.7},
                            ConfidenceConfig()) == pytest.approx(0.7)  # equal terms: that value
    assert frame_confidence({**terms, "photometric": -0.2}, cfg) == 0.0
    # Monotone: a worse term never raises the confidence.
    assert frame_confidence({**terms, "sgbm_density": 0.3}, cfg) < frame_confidence(terms, cfg)
    with pytest.raises(BackendError, match="sgbm_density"):
        frame_confidence({"exposure": 0.9, "photometric": 0.6}, cfg)
    with pytest.raises(BackendError, match="finite"):
        frame_confidence({**terms, "photometric": float("nan")}, cfg)


@pytest.mark.parametrize("bad", [{"weights": (1.0, 1.0)}, {"weights": (1.0, -1.0, 1.0, 1.0)}, {"weights": (0,) * 4},
                                 {"dark_level": 200, "bright_level": 100}, {"zncc_min": 1.5},
                                 {"texture_gradient": float("inf")}])
def test_config_refuses_bad_values_naming_them(bad):
    with pytest.raises(BackendError, match="confidence"):
        ConfidenceConfig(**bad)


def test_zncc_is_high_at_the_true_disparity_only():
    left, right = _pair(shift=4)
    true = zncc_at_disparity(left, right, np.full(left.shape, 4.0, np.float32))
    wrong = zncc_at_disparity(left, right, np.full(left.shape, 9.0, np.float32))
    inner = (slice(5, -5), slice(15, -5))  # away from the borders the warp clamps
    assert true[inner].min() > 0.99
    assert np.median(wrong[inner]) < 0.3


def test_terms_follow_the_depth_and_the_image():
    left, right = _pair(shift=4)
    cfg = ConfidenceConfig(texture_gradient=2.0)
    valid = np.ones(left.shape, bool)
    half = valid.copy()
    half[:, : left.shape[1] // 2] = False
    good = confidence_terms(left, right, np.full(left.shape, 4.0, np.float32), valid, half, cfg)
    bad = confidence_terms(left, right, np.full(left.shape, 11.0, np.float32), valid, half, cfg)
    assert set(good) == set(TERMS)
    assert good["sgbm_density"] == pytest.approx(0.5)
    assert good["exposure"] == 1.0 and good["texture"] > 0.5
    assert good["photometric"] > 0.8 > 0.3 > bad["photometric"]
    dark = confidence_terms(left // 40, right // 40, np.full(left.shape, 4.0, np.float32), valid, half, cfg)
    assert dark["exposure"] < 0.1 and dark["texture"] < good["texture"]
    assert frame_confidence(dark, cfg) < frame_confidence(good, cfg)
    with pytest.raises(BackendError, match="one size"):
        confidence_terms(left, right, np.zeros((3, 3), np.float32), valid, half, cfg)
