"""The per-frame depth confidence without GT (stereonet.confidence): the pure combination and its terms."""

from __future__ import annotations

import numpy as np
import pytest

from stereonet.confidence import (NETWORK_TERMS, ROW_FILL_TERMS, TERMS, ConfidenceConfig, confidence_terms, fill_jump_share,
                                  frame_confidence, sharpness_ratio, zncc_at_disparity)
from stereonet.errors import BackendError


def _pair(shift: int = 4, size: tuple[int, int] = (40, 80), seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A textured grey pair whose true disparity is `shift` px everywhere: right(x) = left(x + shift)."""
    rng = np.random.default_rng(seed)
    h, w = size
    wide = rng.integers(30, 220, (h, w + shift)).astype(np.uint8)
    return wide[:, :w].copy(), wide[:, shift:shift + w].copy()


def test_frame_confidence_is_the_weighted_geometric_mean_of_clipped_terms():
    cfg = ConfidenceConfig(weights=(1.0, 0.0, 2.0, 0.5, 0.0, 0.0, 0.0, 0.0))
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


@pytest.mark.parametrize("bad", [{"weights": (1.0, 1.0)}, {"weights": (1.0, -1.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0)},
                                 {"weights": (0,) * 8},
                                 # seven: one weight per term is owed, sharpness's too
                                 {"weights": (0.5, 0.0, 2.0, 0.0, 2.0, 2.0, 8.0)},
                                 {"agree_px": 0.0}, {"net_lr_px": float("nan")}, {"fill_jump_max": 0.0},
                                 {"sharpness_ref": 0.0},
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
    assert set(good) == set(TERMS) - set(NETWORK_TERMS) - set(ROW_FILL_TERMS)  # no network, no row fill: neither
    assert good["sgbm_density"] == pytest.approx(0.5)
    assert good["exposure"] == 1.0 and good["texture"] > 0.5
    assert good["photometric"] > 0.8 > 0.3 > bad["photometric"]
    dark = confidence_terms(left // 40, right // 40, np.full(left.shape, 4.0, np.float32), valid, half, cfg)
    assert dark["exposure"] < 0.1 and dark["texture"] < good["texture"]
    assert frame_confidence(dark, cfg) < frame_confidence(good, cfg)
    with pytest.raises(BackendError, match="one size"):
        confidence_terms(left, right, np.zeros((3, 3), np.float32), valid, half, cfg)


def test_network_terms_left_out_only_for_a_backend_without_a_network():
    cfg = ConfidenceConfig(weights=(1.0, 0.0, 1.0, 0.0, 2.0, 0.0, 0.0, 0.0))
    base = {"exposure": 0.81, "sgbm_density": 0.64}
    # sgbm: no agreement term, so the mean is over exposure and density alone, with their weights.
    assert frame_confidence(base, cfg) == pytest.approx((0.81 * 0.64) ** 0.5)
    assert frame_confidence({**base, "agreement": 0.25}, cfg) == pytest.approx((0.81 * 0.64 * 0.25 ** 2) ** 0.25)
    with pytest.raises(BackendError, match="no weighted term"):
        frame_confidence({}, ConfidenceConfig(weights=(0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)))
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


def test_fill_jump_share_counts_d1_sized_vertical_jumps_next_to_a_hole_only():
    disp = np.full((4, 5), 20.0, np.float32)
    holes = np.zeros((4, 5), bool)
    assert fill_jump_share(disp, holes) == 0.0  # a flat map has no jump
    disp[2, 1] = 30.0  # 10 px off: a D1 error against the rows above and below it
    assert fill_jump_share(disp, holes) == 0.0  # between two matched pixels: a depth edge, not counted
    holes[2, 1] = True
    assert fill_jump_share(disp, holes) == pytest.approx(2 / 15)  # pairs (1, 2) and (2, 3) of column 1, of 3 x 5
    disp[2, 1] = 22.5  # 2.5 px: under 3 px, not a D1 error
    assert fill_jump_share(disp, holes) == 0.0
    far = np.full((4, 5), 100.0, np.float32)
    far[2, 1] = 104.0  # 4 px but 4 % of 104: not a D1 error either
    assert fill_jump_share(far, holes) == 0.0
    assert fill_jump_share(disp[:1], holes[:1]) == 0.0  # one row: no vertical pair
    with pytest.raises(BackendError, match="fill_jump_share"):
        fill_jump_share(disp, holes[:3])


def test_fill_consistency_only_for_a_row_filled_sgbm_depth_and_falls_with_its_streaks():
    left, right = _pair(shift=4)
    cfg = ConfidenceConfig(texture_gradient=2.0, fill_jump_max=0.1)
    valid = np.ones(left.shape, bool)
    trusted = valid.copy()
    trusted[:, 30:50] = False  # a hole 20 px wide in every row, filled
    clean = np.full(left.shape, 4.0, np.float32)  # the fill continues the rows above and below
    streaky = clean.copy()
    streaky[1::2, 30:50] = 12.0  # every other row of the hole filled 8 px off: a jump at every pair there
    t_clean = confidence_terms(left, right, clean, valid, trusted, cfg, row_filled=True)
    t_streaky = confidence_terms(left, right, streaky, valid, trusted, cfg, row_filled=True)
    assert t_clean["fill_consistency"] == 1.0
    share = (39 * 20) / (39 * 80)  # every one of the 39 row pairs jumps in the hole's 20 columns
    assert t_streaky["fill_consistency"] == pytest.approx(max(0.0, 1 - share / 0.1))  # 0: 25 % is over 10 %
    milder = ConfidenceConfig(texture_gradient=2.0, fill_jump_max=0.5)
    assert confidence_terms(left, right, streaky, valid, trusted, milder, row_filled=True)["fill_consistency"] == \
        pytest.approx(1 - share / 0.5)
    assert "fill_consistency" not in confidence_terms(left, right, streaky, valid, trusted, cfg)  # not row-filled
    # The terms the others share are the same with or without it; only the confidence moves.
    both = confidence_terms(left, right, streaky, valid, trusted, cfg, row_filled=True)
    assert {k: v for k, v in both.items() if k != "fill_consistency"} == confidence_terms(left, right, streaky, valid,
                                                                                         trusted, cfg)
    assert frame_confidence(t_streaky, cfg) < frame_confidence(t_clean, cfg)


def test_a_missing_fill_term_is_left_out_with_its_weight():
    cfg = ConfidenceConfig(weights=(1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 2.0, 0.0))
    base = {"exposure": 0.81, "sgbm_density": 0.64}
    assert frame_confidence(base, cfg) == pytest.approx((0.81 * 0.64) ** 0.5)  # fused / stereonet: no fill term
    assert frame_confidence({**base, "fill_consistency": 0.5}, cfg) == pytest.approx((0.81 * 0.64 * 0.25) ** 0.25)


def test_provenance_of_a_backend_that_does_not_row_fill_leaves_the_fill_term_out():
    """fused and stereonet never compute fill_consistency: their provenance (and so a labelling run's
    config hash) is what it was before the term existed, so runs written then still resume."""
    cfg = ConfidenceConfig()
    full, other = cfg.to_dict(), cfg.to_dict(row_filled=False)
    assert full["fill_jump_max"] == cfg.fill_jump_max and set(full["weights"]) == set(TERMS)
    assert "fill_jump_max" not in other and set(other["weights"]) == set(TERMS) - set(ROW_FILL_TERMS)
    assert {k: v for k, v in full.items() if k not in ("fill_jump_max", "weights")} == \
           {k: v for k, v in other.items() if k != "weights"}


def test_sharpness_falls_with_blur_and_not_with_exposure_or_noise():
    import cv2

    rng = np.random.default_rng(3)
    # A scene with detail at every scale: noise blurred by several widths, summed.
    noise = [rng.normal(0, 40, (120, 200)).astype(np.float32) for _ in range(4)]
    base = sum(cv2.GaussianBlur(n, (0, 0), s) * s for n, s in zip(noise, (0.5, 1, 2, 4)))
    sharp = np.clip(base + 128, 0, 255).astype(np.uint8)
    blurred = cv2.GaussianBlur(sharp, (0, 0), 3.0)
    darker = np.round(sharp.astype(np.float32) * 0.5).astype(np.uint8)
    noisy = np.clip(sharp + rng.normal(0, 12, sharp.shape), 0, 255).astype(np.uint8)
    r = sharpness_ratio(sharp)
    assert sharpness_ratio(blurred) < 0.5 * r
    assert sharpness_ratio(darker) == pytest.approx(r, rel=0.1)  # a ratio: exposure cancels
    assert sharpness_ratio(noisy) > r
    assert sharpness_ratio(np.full((20, 30), 90, np.uint8)) == 0.0  # a flat image has no detail
    # The term: the ratio against the reference, capped at 1 (noise is not rewarded).
    valid, trusted, disp = np.ones(sharp.shape, bool), np.ones(sharp.shape, bool), np.zeros(sharp.shape, np.float32)
    cfg = ConfidenceConfig(sharpness_ref=r)
    assert confidence_terms(sharp, sharp, disp, valid, trusted, cfg)["sharpness"] == pytest.approx(1.0)
    assert confidence_terms(noisy, noisy, disp, valid, trusted, cfg)["sharpness"] == 1.0
    assert confidence_terms(blurred, blurred, disp, valid, trusted, cfg)["sharpness"] == pytest.approx(
        sharpness_ratio(blurred) / r)
