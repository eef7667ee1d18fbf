"""The per-frame depth confidence without GT (stereonet.confidence): the pure combination and its terms."""

from __future__ import annotations

import numpy as np
import pytest

from stereonet.confidence import NETWORK_TERMS, TERMS, ConfidenceConfig, confidence_terms, frame_confidence, zncc_at_disparity
from stereonet.errors import BackendError


def _pair(shift: int = 4, size: tuple[int, int] = (40, 80), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A textured grey pair whose true disparity is `shift` px everywhere: right(x) = left(x + shift)."""
    rng = np.random.default_rng(seed)
    h, w = size
    wide = rng.integers(30, 220, (h, w + shift)).astype(np.uint8)
    return wide[:, :w].copy(), wide[:, shift:shift + w].copy()


def test_frame_confidence_is_the_weighted_geometric_mean_of_clipped_terms():
    cfg = ConfidenceConfig(weights=(1.0, 0.0, 2.0, 0.5, 0.0, 0.0))
    terms = {"exposure": 0.9, "sgbm_density": 0.5, "photometric": 0.64}  # texture: weight 0, may be missing
    assert frame_confidence(terms, cfg) == pytest.approx((0.9 * 0.25 * 0.8) ** (1 / 3.5))
    assert frame_confidence({**terms, "exposure": 1.7}, cfg) == pytest.approx((0.25 * 0.8) ** (1 / 3.5))  # clipped
    assert frame_confidence(dict.fromkeys(TERMS, 0.7), ConfidenceConfig()) == pytest.approx(0.7)  # equal terms: that value
    assert frame_confidence({**terms, "photometric": -0.2}, cfg) == 0.0
    # Monotone: a worse term never raises the confidence.
    assert frame_confidence({**terms, "sgbm_density": 0.3}, cfg) < frame_confidence(terms, cfg)
    with pytest.raises(BackendError, match="sgbm_density"):
        frame_confidence({"exposure": 0.9, "photometric": 0.6}, cfg)
    with pytest.raises(BackendError, match="finite"):
        frame_confidence({**terms, "photometric": float("nan")}, cfg)


@pytest.mark.parametrize("bad", [{"weights": (1.0, 1.0)}, {"weights": (1.0, -1.0, 1.0, 1.0, 0.0, 0.0)}, {"weights": (0,) * 6},
                                 {"agree_px": 0.0}, {"net_lr_px": float("nan")},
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
    assert set(good) == set(TERMS) - set(NETWORK_TERMS)  # no network given: no network terms
    assert good["sgbm_density"] == pytest.approx(0.5)
    assert good["exposure"] == 1.0 and good["texture"] > 0.5
    assert good["photometric"] > 0.8 > 0.3 > bad["photometric"]
    dark = confidence_terms(left // 40, right // 40, np.full(left.shape, 4.0, np.float32), valid, half, cfg)
    assert dark["exposure"] < 0.1 and dark["texture"] < good["texture"]
    assert frame_confidence(dark, cfg) < frame_confidence(good, cfg)
    with pytest.raises(BackendError, match="one size"):
        confidence_terms(left, right, np.zeros((3, 3), np.float32), valid, half, cfg)


def test_network_terms_left_out_only_for_a_backend_without_a_network():
    cfg = ConfidenceConfig(weights=(1.0, 0.0, 1.0, 0.0, 2.0, 0.0))
    base = {"exposure": 0.81, "sgbm_density": 0.64}
    # sgbm: no agreement term, so the mean is over exposure and density alone, with their weights.
    assert frame_confidence(base, cfg) == pytest.approx((0.81 * 0.64) ** 0.5)
    assert frame_confidence({**base, "agreement": 0.25}, cfg) == pytest.approx((0.81 * 0.64 * 0.25 ** 2) ** 0.25)
    with pytest.raises(BackendError, match="no weighted term"):
        frame_confidence({}, ConfidenceConfig(weights=(0.0, 0.0, 0.0, 0.0, 1.0, 0.0)))
    with pytest.raises(BackendError, match="exposure"):  # a term every backend has is never skipped
        frame_confidence({"sgbm_density": 0.5}, cfg)


def test_agreement_and_network_lr_follow_the_network():
    left, right = _pair(shift=4)
    cfg = ConfidenceConfig(texture_gradient=2.0)
    valid = np.ones(left.shape, bool)
    trusted = valid.copy()
    trusted[:, :10] = False
    sgbm = np.full(left.shape, 4.0, np.float32)
    good = np.full(left.shape, 4.0, np.float32)
    half = good.copy()
    half[:20] = 9.0  # off by 5 px on the top half of the rows
    t_good = confidence_terms(left, right, good, valid, trusted, cfg, sgbm, good, good)
    t_half = confidence_terms(left, right, half, valid, trusted, cfg, sgbm, half, good)
    assert t_good["agreement"] == 1.0 and t_half["agreement"] == pytest.approx(0.5)
    # net_lr: share of pixels whose right-view value at the match agrees (the match must be inside).
    assert t_good["net_lr"] == pytest.approx(np.mean(np.arange(80) >= 4))
    assert t_half["net_lr"] == pytest.approx(0.5 * np.mean(np.arange(80) >= 4))
    assert "net_lr" not in confidence_terms(left, right, good, valid, trusted, cfg, sgbm, good)
    with pytest.raises(BackendError, match="net_right"):
        confidence_terms(left, right, good, valid, trusted, cfg, sgbm, good, good[:3])
