"""Filling SGBM's holes (stereonet.fusion): the row runs, and the pick between network and fill."""

from __future__ import annotations

import numpy as np
import pytest

from stereonet.errors import BackendError
from stereonet.fusion import (FEATURES, FusionConfig, fuse_holes, fused_disparity, fusion_features, hole_median,
                              hole_runs, network_answered, prefer_unchecked, right_to_left, unchecked_wins)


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
                                 {"texture_std": 0.0}, {"coefficients": (float("nan"),) * len(FEATURES)},
                                 {"unchecked_margin": -0.1}, {"unchecked_margin": 2.0}, {"unchecked_margin": True},
                                 {"unchecked_right": "yes"}, {"hole_median_passes": -1},
                                 {"hole_median_passes": 1.5}, {"hole_median_passes": True}])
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
        # unchecked_margin None: the right view (truth everywhere) would otherwise correct the border (tested
        # below); hole_median_passes 0: the rule's own values, before the median settles them.
        cfg = FusionConfig(coefficients=coeffs, border=rule, unchecked_margin=None, hole_median_passes=0)
        disp, _, took = fused_disparity(left, right, d_l, truth, net, net, 1.0, cfg)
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


def test_right_to_left_carries_each_right_match_to_the_left_pixel_it_names():
    d_r = np.array([[0, 2, 2, -1, 3, 0, 0, 0]], np.float32)  # x_r 1 -> x 3, x_r 2 -> x 4, x_r 4 -> x 7
    assert right_to_left(d_r)[0].tolist() == [0, 0, 0, 2, 2, 0, 0, 3]
    clash = np.array([[5, 0, 0, 2, 0, 0, 0, 0]], np.float32)  # x_r 0 and x_r 3 both name x 5: the nearer hides the other
    assert right_to_left(clash)[0].tolist() == [0, 0, 0, 0, 0, 5, 0, 0]
    assert right_to_left(np.array([[0, 0, 0, 0, 0, 0, 9, 0]], np.float32)).sum() == 0  # lands right of the image


def test_unchecked_wins_where_it_matches_the_images_better_and_differs():
    left, right, _, _, truth = _scene()
    tex = np.ones(truth.shape, np.float32)
    inner = (slice(4, 20), slice(12, 60))  # away from the borders of the 7 x 7 window and of the right image
    assert unchecked_wins(left, right, truth + 8, truth, tex, 0.0)[inner].all()  # the right match beats a wrong pick
    assert not unchecked_wins(left, right, truth, truth + 8, tex, 0.0)[inner].any()  # ... not the other way round
    assert not unchecked_wins(left, right, truth + 2.5, truth, tex, 0.0)[inner].any()  # within 3 px: no trade
    assert not unchecked_wins(left, right, truth + 8, -np.ones_like(truth), tex, 0.0).any()  # no match
    assert not unchecked_wins(left, right, truth + 8, truth, np.zeros_like(tex), 0.0).any()  # a flat patch proves nothing
    assert not unchecked_wins(left, right, truth + 8, truth, tex, 1.99)[inner].any()  # the margin


def test_prefer_unchecked_tries_each_candidate_in_turn_inside_the_mask():
    left, right, _, _, truth = _scene()
    disp = truth + 8.0  # a wrong value everywhere
    where = np.zeros(truth.shape, bool)
    where[:, 16:44] = True
    first = np.where((np.arange(64) >= 20) & (np.arange(64) < 30), truth, -1).astype(np.float32)
    second = np.where((np.arange(64) >= 30) & (np.arange(64) < 40), truth, 0).astype(np.float32)
    out, replaced = prefer_unchecked(left, right, disp, where, [first, second], FusionConfig())
    inner = np.ix_(np.r_[4:20], np.r_[22:27, 33:38])  # away from where one candidate's window meets the other's
    assert np.allclose(out[inner], truth[inner]) and replaced[inner].all()
    assert (out[~where] == disp[~where]).all() and not replaced[~where].any()
    assert np.allclose(out[:, 44:], disp[:, 44:])


def test_fused_disparity_takes_sgbms_unchecked_match_where_it_matches_better():
    left, right, _, _, truth = _scene()
    d_l = truth.copy()
    d_l[:, 20:40] = -1  # SGBM's hole ...
    d_l[:, 24:28] = truth[:, 24:28]  # ... where it did match these pixels right,
    d_r = truth.copy()
    d_r[:, 20:24] = truth[:, 20:24] + 3  # but the right view disagrees at their match: the check fails
    net = truth + 8.0  # a wrong network, taken everywhere in the holes
    rows = np.r_[3:21]
    for margin, expect in ((0.0, truth), (None, net)):
        cfg = FusionConfig(coefficients=_coefficients(5.0), unchecked_margin=margin, unchecked_right=False)
        disp, trusted, took = fused_disparity(left, right, d_l, d_r, net, net, 1.0, cfg)
        assert not trusted[:, 24:28].any()
        assert np.allclose(disp[rows, 24:28], expect[rows, 24:28])
        assert took[rows, 24:28].all() == (margin is None)  # a replaced pixel did not take the network
        assert np.allclose(disp[rows, 32:38], net[rows, 32:38])  # no unchecked match there


def test_the_image_border_takes_the_right_views_match_where_it_matches_better():
    # As in the border test above: SGBM's left view has no match in the left 8 columns, the network
    # guesses a near surface there; the right view saw the true 4 px, which lands on x >= 4.
    left, right, _, trusted, truth = _scene(1)
    trusted[:, :8] = False
    d_l = np.where(trusted, truth, -1).astype(np.float32)
    net = truth.copy()
    net[:, :8] = 12.0
    disp, _, took = fused_disparity(left, right, d_l, truth, net, net, 1.0, FusionConfig(coefficients=_coefficients(-5.0)))
    rows = np.r_[3:5, 6:21]  # row 5 has no trusted pixel, so no fill and no unchecked rule
    assert np.allclose(disp[rows, 4:8], truth[rows, 4:8]) and not took[:, :8].any()
    assert (disp[rows, :3] == 12.0).all()  # x - 4 < 0: the right view never saw these pixels


def test_hole_median_settles_speckle_and_keeps_the_anchors():
    disp = np.full((20, 30), 10.0, np.float32)
    fixed = np.zeros(disp.shape, bool)
    fixed[:, :8] = True
    disp[:, :8] = 4.0  # an anchored surface at 4 px ...
    disp[3, 2] = 50.0  # ... with one wild anchor, which stays
    disp[10, 20] = disp[15, 25] = 30.0  # speckle in the hole
    disp[:, 8:10] = 30.0  # a thin wrong band along the anchors
    assert (hole_median(disp, fixed, 0) == disp).all()
    out = hole_median(disp, fixed, 4)
    assert (out[fixed] == disp[fixed]).all()
    assert out[10, 20] == 10.0 and out[15, 25] == 10.0  # one value against 24 neighbours
    assert (out[2:18, 8:10] != 30.0).all()  # the band sits between 4 and 10 px, not on its own value
    assert (out[:, 14:] == 10.0).all()  # away from the edge, the hole's own value is kept


def test_fused_disparity_settles_hole_speckle_and_keeps_trusted_pixels():
    left, right, _, trusted, truth = _scene()
    d_l = np.where(trusted, truth, -1).astype(np.float32)
    net = truth + 8.0  # wrong, and taken everywhere in the holes ...
    net[:, 22:38] = truth[:, 22:38]  # ... but right in the hole's core,
    net[10, 30] = truth[10, 30] + 9.0  # bar one speckle
    coeffs = _coefficients(5.0)
    raw, _, _ = fused_disparity(left, right, d_l, truth, net, net, 1.0,
                                FusionConfig(coefficients=coeffs, unchecked_margin=None, hole_median_passes=0))
    settled, trusted_out, took = fused_disparity(left, right, d_l, truth, net, net, 1.0,
                                                 FusionConfig(coefficients=coeffs, unchecked_margin=None))
    assert raw[10, 30] == truth[10, 30] + 9.0 and settled[10, 30] == truth[10, 30]
    assert (settled[trusted_out] == truth[trusted_out]).all()
    assert took[10, 30]  # the pick is reported as the rule made it
