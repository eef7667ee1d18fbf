"""Filling SGBM's holes (stereonet.fusion): the row runs, and the pick between network and fill."""

from __future__ import annotations

import numpy as np
import pytest

from stereonet.errors import BackendError
from stereonet.fusion import (FEATURES, FusionConfig, fuse_holes, fused_disparity, fusion_features, hole_runs,
                              network_answered)


def test_hole_runs_give_the_background_fill_width_gap_and_openness():
    disp = np.array([[5, 0, 0, 9, 0, 0], [0, 0, 0, 0, 0, 0]], np.float32)
    trusted = disp > 0
    runs = hole_runs(disp, trusted)
    assert runs["fill"][0].tolist() == [5, 5, 5, 9, 9, 9]  # min of the bounds; the open end copies its one bound
    assert runs["high"][0].tolist() == [5, 9, 9, 9, 9, 9]  # max of the bounds
    assert runs["width"][0].tolist() == [0, 2, 2, 0, 2, 2]
    assert runs["gap"][0].tolist() == [0, 4, 4, 0, 0, 0]
    assert runs["open"][0].tolist() == [False, False, False, False, True, True]
    assert runs["fill"][1].tolist() == [0] * 6 and runs["open"][1].all()  # no trusted pixel in the row


def _scene(seed: int = 0):
    rng = np.random.default_rng(seed)
    h, w, d = 24, 64, 4
    wide = rng.integers(30, 220, (h, w + d)).astype(np.uint8)
    left, right = wide[:, :w].copy(), wide[:, d:d + w].copy()
    truth = np.full((h, w), float(d), np.float32)
    trusted = np.ones((h, w), bool)
    trusted[:, 20:40] = False  # a hole
    trusted[5] = False  # a row SGBM matched nowhere
    return left, right, np.where(trusted, truth, 0), trusted, truth


def _coefficients(bias: float) -> tuple[float, ...]:
    return (bias,) + (0.0,) * (len(FEATURES) - 1)


def test_fuse_holes_takes_the_network_or_the_fill_as_the_model_says():
    left, right, sgbm, trusted, truth = _scene()
    net = truth + 2.0  # the network is off by 2 px everywhere
    valid = np.ones_like(trusted)
    for bias, expect_net in ((-5.0, False), (5.0, True)):
        cfg = FusionConfig(coefficients=_coefficients(bias))
        fused, took = fuse_holes(left, right, sgbm, trusted, -np.ones_like(net), net, net, valid, cfg)
        assert (fused[trusted] == truth[trusted]).all()  # SGBM's trusted pixels are never replaced
        hole = ~trusted
        hole[5] = False
        assert (took[hole] == expect_net).all()
        assert np.allclose(fused[hole], (net if expect_net else truth)[hole])
        assert took[5].all() and np.allclose(fused[5], net[5])  # no fill in that row: the network
    # The default model prefers the candidate that explains the images: here the fill is exact.
    fused, took = fuse_holes(left, right, sgbm, trusted, -np.ones_like(net), truth + 6.0, truth + 6.0, valid,
                             FusionConfig())
    assert np.mean(took[:, 22:38][np.arange(24) != 5]) < 0.1


def test_fuse_holes_leaves_the_fill_where_the_network_did_not_answer():
    left, right, sgbm, trusted, truth = _scene()
    valid = np.zeros_like(trusted)
    fused, took = fuse_holes(left, right, sgbm, trusted, -np.ones_like(truth), truth + 2, truth + 2, valid,
                             FusionConfig(coefficients=_coefficients(5.0)))
    assert not took.any()
    with pytest.raises(BackendError, match="one size"):
        fuse_holes(left, right, sgbm, trusted, truth[:3], truth, truth, valid, FusionConfig())


@pytest.mark.parametrize("bad", [{"coefficients": (1.0,)}, {"threshold": 1.0}, {"density_radius": 0},
                                 {"texture_std": 0.0}, {"coefficients": (float("nan"),) * len(FEATURES)}])
def test_config_refuses_bad_values(bad):
    with pytest.raises(BackendError, match="fusion"):
        FusionConfig(**bad)


def test_features_flag_a_network_nearer_than_both_bounds_and_pool_over_the_hole():
    left, right, sgbm, trusted, truth = _scene()
    net = truth.copy()
    net[:, 25:30] = truth[:, 25:30] + 8  # nearer than both bounds (a foreground smeared into the hole)
    net[:, 32:36] = truth[:, 32:36] - 2  # farther than the fill
    feats, fill = fusion_features(left, right, sgbm, trusted, -np.ones_like(net), net, net, FusionConfig())
    f = {name: feats[..., i] for i, name in enumerate(FEATURES)}
    row = 10
    assert np.allclose(f["net_above_bounds"][row, 25:30], np.log1p(8)) and (f["net_above_bounds"][row, 32:36] == 0).all()
    assert np.allclose(f["net_below_fill"][row, 32:36], np.log1p(2)) and (f["net_below_fill"][row, 25:30] == 0).all()
    # zncc_gain_area: the mean of zncc_gain over the hole pixels of the window, the same inside a uniform hole.
    r = FusionConfig().density_radius
    window = (slice(12 - r, 12 + r + 1), slice(22 - r, 22 + r + 1))
    hole = ~trusted[window]
    assert f["zncc_gain_area"][12, 22] == pytest.approx(f["zncc_gain"][window][hole].mean(), abs=1e-4)
    assert (f["zncc_gain_area"][13:, :10] == 0).all()  # no hole pixel within the window (row 5 is a hole)


def test_fused_disparity_is_dense_keeps_sgbm_and_fills_by_the_rule():
    left, right, _, trusted, truth = _scene()
    trusted[:, :4] = False  # the matches left of the right image (x - 4 < 0) fail the left-right check
    d_l = np.where(trusted, truth, -1).astype(np.float32)
    d_r = truth.copy()  # the right view agrees wherever the left matched
    net = truth + 2.0
    for bias, expect_net in ((-5.0, False), (5.0, True)):
        disp, sgbm_ok, took = fused_disparity(left, right, d_l, d_r, net, net, 1.0,
                                              FusionConfig(coefficients=_coefficients(bias)))
        assert (sgbm_ok == trusted).all() and (disp > 0).all()
        assert (disp[trusted] == truth[trusted]).all()
        hole = ~trusted & trusted.any(axis=1, keepdims=True) & (np.arange(64) >= 6)  # the network answers at x >= 6
        assert (took[hole] == expect_net).all()
        assert np.allclose(disp[hole], (net if expect_net else truth)[hole])


def test_network_answered_is_where_the_match_lies_inside_the_right_image():
    net = np.array([[0.5, 3.0, 2.0, 0.0, np.nan, 6.0]], np.float32)
    assert network_answered(net)[0].tolist() == [False, False, True, False, False, False]  # x - d >= 0, d > 0


def test_the_image_border_takes_the_nearer_of_the_networks_guess_and_the_row_fill():
    # The left 8 columns: the network's match lies left of the right image (x - d < 0), SGBM has none.
    left, right, _, trusted, truth = _scene(1)
    trusted[:, :8] = False
    d_l = np.where(trusted, truth, -1).astype(np.float32)
    net = truth.copy()
    net[:, :8] = 12.0  # a near surface at the border: x - 12 < 0 there
    net[:12, :4] = 3.5  # ... whose top-left corner the network puts farther than the row fill (4 px)
    border = np.zeros(truth.shape, bool)
    border[:, :8] = True  # row 5 too, which SGBM matched nowhere
    far = border & (net < 4)
    coeffs = _coefficients(-5.0)  # holes inside the image keep the fill

    def fuse(rule: str) -> np.ndarray:
        disp, _, took = fused_disparity(left, right, d_l, truth, net, net, 1.0, FusionConfig(coefficients=coeffs, border=rule))
        assert not took[border].any()  # a guess is not a network match
        assert (disp[trusted] == truth[trusted]).all()
        return disp

    nearer, guess, fill = fuse("nearer"), fuse("network"), fuse("fill")
    assert (guess[border] == net[border]).all()
    assert np.allclose(fill[border], 4.0)  # the row's first answered value, copied to the border
    assert (nearer[border & ~far] == 12.0).all() and (nearer[far & (np.arange(24) != 5)[:, None]] == 4.0).all()
    assert (nearer[5, :4] == 3.5).all()  # a row without a trusted pixel has no fill: the guess
    assert (fill[~border] == guess[~border]).all() and (nearer[~border] == guess[~border]).all()
    with pytest.raises(BackendError, match="border must be one of"):
        FusionConfig(border="guess")
